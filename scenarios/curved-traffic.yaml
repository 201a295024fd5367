name: curved-traffic
description: "The reference task. Two lanes, left and right curves of 35-80 m radius, 8 IDM vehicles."
extends: curved-clear.yaml
road:
  segments:
    - straight: {length_m: 40}
    - arc: {radius_m: 60, angle_deg: 90, direction: left}
    - straight: {length_m: 30}
    - arc: {radius_m: 35, angle_deg: 120, direction: right}
    - straight: {length_m: 30}
    - arc: {radius_m: 80, angle_deg: 60, direction: left}
    - straight: {length_m: 60}
traffic:
  vehicles: 8
  speed_kmh: [15, 25]
  behavior: idm
