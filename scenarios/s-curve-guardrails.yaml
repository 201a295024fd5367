name: s-curve-guardrails
description: "Tight S-bends of 40 m radius between guardrails, light traffic."
extends: _base.yaml
road:
  guardrails: true
  segments:
    - straight: {length_m: 30}
    - arc: {radius_m: 40, angle_deg: 100, direction: left}
    - arc: {radius_m: 40, angle_deg: 100, direction: right}
    - arc: {radius_m: 40, angle_deg: 100, direction: left}
    - arc: {radius_m: 40, angle_deg: 100, direction: right}
    - straight: {length_m: 40}
traffic:
  vehicles: 4
  speed_kmh: [15, 22]
