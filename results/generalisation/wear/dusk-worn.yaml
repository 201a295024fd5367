name: dusk-worn
description: "fog-worn-markings without the fog: the reference task at dusk in clear weather, 60% of the paint worn away."
extends: curved-traffic
conditions:
  lighting: dusk
  weather: clear
  marking_wear: 0.6
