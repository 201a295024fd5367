# Whether bf16 changes what is learned: ppo-pid x seeds 0-2 on curved-traffic at the quick budget in bf16, with
# the paper's PPO table (lkbench's defaults when it was made). Remade by results/precision/reproduce.sh.
methods: [ppo-pid]
scenarios: [curved-traffic]
seeds: [0, 1, 2]
budget: quick
trials: 100
workers: 2
compare: false
out: runs/precision/bf16
set: [precision=bf16, learning_rate=0.0003, batch_size=64, learning_rate_schedule=constant, log_std_init=0.0, normalize_reward=False]
