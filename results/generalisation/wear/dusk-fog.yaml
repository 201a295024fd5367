name: dusk-fog
description: "fog-worn-markings without the wear: the reference task at dusk in fog, the paint intact."
extends: curved-traffic
conditions:
  lighting: dusk
  weather: fog
  marking_wear: 0.0
