name: night-rain
description: "The reference task at night in rain (a generalisation test for the camera)."
extends: curved-traffic.yaml
conditions:
  lighting: night
  weather: rain
