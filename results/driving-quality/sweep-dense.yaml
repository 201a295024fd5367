# The control of sweep-headway-dense.yaml: blip-fuseppo trained on dense-traffic with the paper's reward (no
# headway term), seed 0 at the standard budget, evaluated on 100 trials of dense-traffic and of curved-traffic.
# Remade, resumably, by results/driving-quality/reproduce.sh.
methods: [blip-fuseppo]
scenarios: [dense-traffic]
seeds: [0]
budget: standard
trials: 100
eval_scenarios: [curved-traffic]
eval_trials: 100
workers: 1
compare: false
out: results/driving-quality/runs-dense
set: [precision=fp32]
