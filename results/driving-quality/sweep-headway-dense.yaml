# Why the headway term is not learned on curved-traffic (notes.md): it bites on 2.5 % of the steps there. The
# same term where slow leaders are common: blip-fuseppo trained on dense-traffic (16 vehicles at 12-28 km/h) with
# the headway term of sweep-headway.yaml, seed 0 at the standard budget, evaluated on 100 trials of dense-traffic
# and of curved-traffic. sweep-dense.yaml is the same run without the term: compare sets the two side by side.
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
out: results/driving-quality/runs-headway-dense
set: [precision=fp32, scenario.reward.headway.min_s=1.5, scenario.reward.headway.weight=0.3]
