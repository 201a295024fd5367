# The reference comparison's learners: the six learned methods x training seeds 0-4 on curved-traffic at the
# standard budget (100,000 steps, 64 px camera), 100 evaluation trials each (and every checkpoint on 20: the
# sample-efficiency figure), 20 trials each on the named conditions. Every seed in fp32, whatever the CPU (auto
# would pick bf16 on AMX machines only). Remade, resumably, by results/reproduce-standard.sh.
methods: [blip-fuseppo, ppo-pid, ppo, blip-fuseppo-linear, vl-safe, ddpg]
scenarios: [curved-traffic]
seeds: [0, 1, 2, 3, 4]
budget: standard
trials: 100
eval_scenarios: [night-rain, fog-worn-markings, dense-traffic]
eval_trials: 20
workers: 2
compare: false
out: results/standard/runs
set: [precision=fp32]
