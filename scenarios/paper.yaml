name: paper
description: "Closest to the paper's track. Two 5 m lanes, left and right curves, guardrails, 20 km/h traffic."
extends: _base.yaml
road:
  lanes: 2
  lane_width_m: 5.0
  guardrails: true
  shoulder_m: 1.0   # the guardrail 2.5 + 1 = 3.5 m from a lane centre: the middle of the LiDAR bonus band
  speed_limit_kmh: 30
  segments:
    - straight: {length_m: 50}
    - arc: {radius_m: 50, angle_deg: 90, direction: right}
    - straight: {length_m: 40}
    - arc: {radius_m: 70, angle_deg: 90, direction: left}
    - straight: {length_m: 30}
    - arc: {radius_m: 45, angle_deg: 180, direction: right}
    - straight: {length_m: 50}
traffic:
  vehicles: 6
  speed_kmh: [20, 20]
ego:
  speed_kmh: 20
episode:
  duration_s: 90
