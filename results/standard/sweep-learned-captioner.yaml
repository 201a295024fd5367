# blip-fuseppo with its captions read from the camera frame by the learned captioner instead of the simulator's
# truth, beside sweep.yaml's runs ("do words from the image help"), in a folder of its own (run folders are named
# by method): compare shows it as "blip-fuseppo (captioner learned)".
methods: [blip-fuseppo]
scenarios: [curved-traffic]
seeds: [0, 1, 2, 3, 4]
budget: standard
trials: 100
eval_scenarios: [night-rain, fog-worn-markings, dense-traffic]
eval_trials: 20
workers: 2
compare: false
out: results/standard/runs-learned-captioner
set: [scenario.semantic.captioner=learned, precision=fp32]
