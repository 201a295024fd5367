# ppo-pid with the paper's front camera (paper-front) beside the bird's-eye view (paper), seeds 0-1, quick
# budget. Remade by results/front-camera/reproduce.sh.
methods: [ppo-pid]
scenarios: [paper, paper-front]
seeds: [0, 1]
budget: quick
workers: 1
compare: false
out: results/front-camera/runs
