name: curved-traffic-headway
description: "The reference task with a safe gap as part of it: the paper's reward plus a term for keeping 1.5 s to the car ahead (not the paper's)."
extends: curved-traffic.yaml
reward:
  headway:
    min_s: 1.5   # the time gap (gap / own speed) below which the term penalises
    weight: 0.3  # at 0.75 s it costs 0.15 a step, about what the lane term loses 1 m off centre (0.14)
