# The generalisation reference experiment: the learners trained on the procedural family (every training
# level, drawn afresh at each reset) at the standard budget, seeds 0-2 (the classical references: sweep-references.yaml).
# Each run is evaluated on test levels 0-99 of the family (levels no training ever draws), on the levels it
# trained on (the generalisation gap), on 100 trials of curved-traffic and 20 each of the named conditions.
# Remade, resumably, by results/generalisation/reproduce.sh.
methods: [blip-fuseppo, ppo-pid, ppo, vl-safe, ddpg]
scenarios: [procedural-family]
seeds: [0, 1, 2]
budget: standard
trials: 100
eval_training_levels: true
eval_scenarios: [curved-traffic, night-rain, fog-worn-markings, dense-traffic]
eval_trials: 20
eval_trials_per_scenario: {curved-traffic: 100}
# One run at a time on one core (its training's torch thread, its evaluation's process), beside reproduce.sh's
# other lane on the other core. Seed 0's five runs trained with threads: 2 (before 2026-12-24, their status.json):
# a run repeats bit for bit only with its own thread count, so a remake trains those anew, another draw of each.
workers: 1
threads: 1
compare: false
out: results/generalisation/runs
# Every seed in one precision, whatever the CPU (auto picks bf16 where the CPU computes it natively: AMX, AVX512-BF16).
set: [precision=fp32]
