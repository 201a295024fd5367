# The two classical references on the same evaluations as sweep.yaml's learners: pid (the oracle, on the
# simulator's ground truth) and pid-sensors (the learners' sensors only). Neither trains: one seed each.
methods: [pid, pid-sensors]
scenarios: [procedural-family]
seeds: [0]
budget: standard
trials: 100
eval_training_levels: true
eval_scenarios: [curved-traffic, night-rain, fog-worn-markings, dense-traffic]
eval_trials: 20
eval_trials_per_scenario: {curved-traffic: 100}
workers: 1
threads: 2
compare: false
out: results/generalisation/runs
