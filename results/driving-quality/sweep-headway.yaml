# Issue 41's headway experiment: blip-fuseppo trained with a safe gap as part of its reward
# (curved-traffic-headway: the paper's reward plus a term for keeping 1.5 s to the car ahead) at the standard
# budget, seeds 0-2, evaluated on curved-traffic and the named conditions as results/standard's runs were
# (their seeds 0-2 are the runs without the term). Remade, resumably, by results/driving-quality/reproduce.sh.
methods: [blip-fuseppo]
scenarios: [curved-traffic-headway]
seeds: [0, 1, 2]
budget: standard
trials: 100
eval_scenarios: [curved-traffic, night-rain, fog-worn-markings, dense-traffic]
eval_trials: 20
eval_trials_per_scenario: {curved-traffic: 100}
workers: 2
compare: false
out: results/driving-quality/runs-headway
set: [precision=fp32]
