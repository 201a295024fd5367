# blip-fuseppo with captions from the camera image (the learned captioner) instead of the simulator's truth,
# trained on the procedural family: the honest test of whether words help generalisation. Its own folder,
# because run folders are named by method.
methods: [blip-fuseppo]
scenarios: [procedural-family]
seeds: [0, 1, 2]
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
out: results/generalisation/runs-learned-captioner
set: [precision=fp32, scenario.semantic.captioner=learned]
