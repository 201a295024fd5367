name: fog-worn-markings
description: "The reference task in fog with 60% of the lane-marking paint worn away."
extends: curved-traffic.yaml
conditions:
  lighting: dusk
  weather: fog
  marking_wear: 0.6
