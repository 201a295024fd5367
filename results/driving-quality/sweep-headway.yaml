# The driving-quality headway experiment: blip-fuseppo trained on curved-traffic with a safe gap as part of its reward
# (the paper's reward plus a term for keeping 1.5 s to the car ahead: the values of the shipped
# curved-traffic-headway) at the standard budget, seeds 0-2, evaluated as results/standard's runs were, whose
# seeds 0-2 are the runs without the term. Trained on curved-traffic itself with the term set, so that compare
# shows these runs beside those, in the same tables, as "blip-fuseppo (headway reward 1.5 s)".
# Remade, resumably, by results/driving-quality/reproduce.sh.
methods: [blip-fuseppo]
scenarios: [curved-traffic]
seeds: [0, 1, 2]
budget: standard
trials: 100
eval_scenarios: [night-rain, fog-worn-markings, dense-traffic]
eval_trials: 20
workers: 2
compare: false
out: results/driving-quality/runs-headway
set: [precision=fp32, scenario.reward.headway.min_s=1.5, scenario.reward.headway.weight=0.3]
