name: dense-traffic
description: "The reference road with 16 vehicles and lane-changing, aggressive drivers."
extends: curved-traffic.yaml
traffic:
  vehicles: 16
  speed_kmh: [12, 28]
  behavior: aggressive
  lane_changes: true
