# The first comparison's learners: every learned method x seeds 0-2 on curved-traffic at the quick budget
# (8,192 steps), 100 evaluation trials each, 20 each on the named conditions. Remade by results/reproduce.sh.
methods: [ddpg, blip-fuseppo, ppo-pid, ppo, blip-fuseppo-linear, vl-safe]
scenarios: [curved-traffic]
seeds: [0, 1, 2]
budget: quick
trials: 100
eval_scenarios: [night-rain, fog-worn-markings]
eval_trials: 20
workers: 2
compare: false
out: runs/first-comparison
