# The two classical references evaluated as this folder's learners are (100 trials of curved-traffic, 20 each
# of night-rain, fog-worn-markings and dense-traffic): pid (the oracle, on the simulator's ground truth) and
# pid-sensors (the learners' sensors only). Neither trains: one seed each. Evaluated again here, not taken
# from results/standard, because those logs were written before the leader's gap and speed were logged, so
# their headway and time to collision, the figures the headway term is about, are not in them.
# Remade by results/driving-quality/reproduce.sh.
methods: [pid, pid-sensors]
scenarios: [curved-traffic]
seeds: [0]
budget: standard
trials: 100
eval_scenarios: [night-rain, fog-worn-markings, dense-traffic]
eval_trials: 20
workers: 1
compare: false
out: results/driving-quality/runs-references
