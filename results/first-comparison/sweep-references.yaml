# The first comparison's classical reference, pid (the oracle, on ground truth), under sweep.yaml's protocol.
methods: [pid]
scenarios: [curved-traffic]
seeds: [0]
budget: quick
trials: 100
eval_scenarios: [night-rain, fog-worn-markings]
eval_trials: 20
workers: 2
compare: false
out: runs/first-comparison
