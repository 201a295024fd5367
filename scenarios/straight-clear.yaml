name: straight-clear
description: "Two-lane straight road, no traffic, clear day: the easiest case."
extends: _base.yaml
road:
  segments:
    - straight: {length_m: 400}
