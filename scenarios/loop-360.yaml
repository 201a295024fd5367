name: loop-360
description: "A full 360-degree circle of 50 m radius after a straight (arcs above 180 degrees are split)."
extends: _base.yaml
road:
  segments:
    - straight: {length_m: 30}
    - arc: {radius_m: 50, angle_deg: 360, direction: left}
    - straight: {length_m: 30}
