name: loop-360
description: "A closed ring of 50 m radius: one 360-degree arc (highway-env pieces are split at 90 degrees)."
extends: _base.yaml
road:
  segments:
    - arc: {radius_m: 50, angle_deg: 360, direction: left}
