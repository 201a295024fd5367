name: curved-clear
description: "Two-lane road with left and right curves of 40-80 m radius and no traffic."
extends: _base.yaml
road:
  segments:
    - straight: {length_m: 40}
    - arc: {radius_m: 60, angle_deg: 90, direction: left}
    - straight: {length_m: 30}
    - arc: {radius_m: 40, angle_deg: 120, direction: right}
    - straight: {length_m: 30}
    - arc: {radius_m: 80, angle_deg: 60, direction: left}
    - straight: {length_m: 60}
