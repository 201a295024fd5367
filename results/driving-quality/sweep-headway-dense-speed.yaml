# Whether the headway term is learned once the learner observes its own speed (notes.md: no learner observes
# it, and the term is defined in time, gap over speed): sweep-headway-dense.yaml's run (blip-fuseppo trained on
# dense-traffic with the headway term, seed 0, standard budget) with the PID feature's speed offset on
# (pid.speed_target_kmh at the reward's 20 km/h target), evaluated on 100 trials of dense-traffic and of
# curved-traffic; sweep-headway-dense.yaml's run is the same without the offset.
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
out: results/driving-quality/runs-headway-dense-speed
set: [precision=fp32, scenario.reward.headway.min_s=1.5, scenario.reward.headway.weight=0.3, scenario.pid.speed_target_kmh=20]
