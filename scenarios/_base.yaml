# Shared defaults of the shipped scenarios (files starting with '_' are bases, not listed).
name: base
description: "Two 4 m lanes, the paper's reward and sensors, 20 km/h target."
road:
  lanes: 2
  lane_width_m: 4.0
  guardrails: false
  speed_limit_kmh: 30
  segments:
    - straight: {length_m: 200}
ego:
  speed_kmh: 15
  start: cyclic
episode:
  duration_s: 60
  policy_hz: 10
  simulation_hz: 10
