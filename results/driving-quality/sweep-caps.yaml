# The driving-quality CAPS experiment: blip-fuseppo, vl-safe and ddpg on curved-traffic at the standard budget with both
# CAPS terms on (the same weights for all: CAPS is a setting of the learners), seeds 0-2, evaluated as
# results/standard's runs were (100 trials of curved-traffic, 20 each of night-rain, fog-worn-markings and
# dense-traffic; two runs side by side, one torch thread each, fp32), so that its seeds 0-2 are the runs
# without. compare shows these runs as "METHOD (CAPS temporal 0.1, spatial 0.1)".
# Remade, resumably, by results/driving-quality/reproduce.sh, which runs them one at a time in two lanes, each
# method's in a folder of its own (runs-caps for blip-fuseppo, runs-caps-ddpg, runs-caps-vl-safe), so that two
# can train at once: a sweep holds its folder.
methods: [blip-fuseppo, vl-safe, ddpg]
scenarios: [curved-traffic]
seeds: [0, 1, 2]
budget: standard
trials: 100
eval_scenarios: [night-rain, fog-worn-markings, dense-traffic]
eval_trials: 20
workers: 2
compare: false
out: results/driving-quality/runs-caps
set: [precision=fp32, caps_temporal=0.1, caps_spatial=0.1]
