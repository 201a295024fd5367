# The reference comparison's classical references: pid (the oracle, on ground truth) and pid-sensors (the
# learners' sensors only), under the same protocol as sweep.yaml.
methods: [pid, pid-sensors]
scenarios: [curved-traffic]
seeds: [0]
budget: standard
trials: 100
eval_scenarios: [night-rain, fog-worn-markings, dense-traffic]
eval_trials: 20
workers: 2
compare: false
out: results/standard/runs
