# blip-fuseppo trained on the first 1, 10 and 100 training levels of the procedural family (seeds 0-2): with
# sweep.yaml's runs on every level they make the figure of test error against the number of training levels.
methods: [blip-fuseppo]
scenarios: [procedural-family]
seeds: [0, 1, 2]
train_levels: [1, 10, 100]
budget: standard
trials: 100
eval_training_levels: true
eval_scenarios: [curved-traffic, night-rain, fog-worn-markings, dense-traffic]
eval_trials: 20
eval_trials_per_scenario: {curved-traffic: 100}
# One run at a time on one core, beside reproduce.sh's other lane (sweep.yaml's runs) on the other.
workers: 1
threads: 1
compare: false
out: results/generalisation/runs-levels
set: [precision=fp32]
