"""`lkbench compare`: grouping and its refusals, seed aggregation with known answers, every table format
parsed back, every figure written; synthetic run folders with hand-made logs, then real ones."""

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import torch
import yaml

from lkbench.aggregate import (
    CompareInputError,
    Evaluation,
    _iqm,
    aggregate,
    find_run_folders,
    group_evaluations,
    read_evaluations,
    rerun_command,
)
from lkbench.compare import compare
from lkbench.metrics import compute_metrics
from lkbench.protocol import EVAL_SEED_BASE

LANE_M = 4.0
STEPS_PER_TRIAL = 20


def fake_run(
    root,
    name,
    method="ppo",
    seed=0,
    offsets=(0.1, 0.1),
    departed=None,
    budget="quick",
    steps=8192,
    scenario="curved-traffic",
    trained_on=None,
    seed_base=EVAL_SEED_BASE,
    state="complete",
    suffix="",
    ends=None,
    leader=False,
    train_levels=None,
    levels=None,
    conditions=None,
    config=None,
):
    """A run folder (or one more evaluation in it) whose trial i drives at constant offset ``offsets[i]``
    and ends by ``ends[i]`` (default: ``lane_departure`` where it departed, else ``duration``); its logs
    are those of an lkbench before the leader columns, or with ``leader`` hold a car 10 m ahead at 4 m/s (at
    ``leader`` m/s where it is a number; the ego drives 5.6).
    On a scenario family: ``train_levels`` as the run's config records it, ``levels`` (``test`` or
    ``training``) as its evaluation does, and ``conditions`` the episode log's per-trial columns (lighting,
    weather, marking_wear: a list each), which logs of an lkbench before them lack. ``config``: more of
    ``config.yaml`` (``method_settings``, ``scenario``: the settings a group's name shows)."""
    folder = root / name
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "status.json").write_text(json.dumps({"state": state, "wall_s": 12.0}))
    (folder / "config.yaml").write_text(
        yaml.safe_dump(
            {
                "method": method,
                "seed": seed,
                "budget": budget,
                "command": ["lkbench", "run", "--method", method],
                **({"train_levels": train_levels} if train_levels is not None else {}),
                **(config or {}),
            }
        )
    )
    timesteps = np.linspace(200, steps, 12).astype(int)
    pd.DataFrame(
        {
            "timestep": timesteps,
            "return": np.linspace(-5, 5, 12) + seed,
            "length": 100,
            "mean_abs_offset_m": np.linspace(1, 0.2, 12),
            "mean_speed_kmh": 18.0,
        }
    ).to_csv(folder / "train.csv", index=False)
    trials = len(offsets)
    departed = [False] * trials if departed is None else departed
    steps_log = pd.DataFrame(
        {
            "trial": np.repeat(np.arange(trials), STEPS_PER_TRIAL),
            "t": np.tile(np.arange(STEPS_PER_TRIAL) / 10, trials),
            "offset_m": np.repeat(offsets, STEPS_PER_TRIAL),
            "speed_kmh": 20.0,
            "steering": np.tile(np.linspace(-0.05, 0.05, STEPS_PER_TRIAL), trials),
            "reward": 0.5,
            "lidar_min_m": 9.0,
            "caption": "",
            **({"leader_gap_m": 10.0, "leader_speed_mps": 4.0 if leader is True else leader} if leader else {}),
        }
    )
    episodes = pd.DataFrame(
        {
            "trial": np.arange(trials),
            "seed": seed_base + np.arange(trials),
            "steps": STEPS_PER_TRIAL,
            "return": 10.0,
            "departed": departed,
            "collided": False,
            "completion": [0.5 if d else 1.0 for d in departed],
            "end_reason": ends or ["lane_departure" if d else "duration" for d in departed],
            **(conditions or {}),
        }
    )
    steps_log.to_parquet(folder / f"eval_steps{suffix}.parquet")
    episodes.to_parquet(folder / f"eval_episodes{suffix}.parquet")
    metrics = compute_metrics(steps_log, episodes, LANE_M, 20.0)
    (folder / f"eval{suffix}.json").write_text(
        json.dumps(
            {
                **metrics,
                "method": method,
                "seed": seed,
                "budget": budget,
                "steps_trained": steps if method != "pid" else 0,
                "trained_on": trained_on or scenario,
                "scenario": scenario,
                "trials": trials,
                "eval_seed_base": seed_base,
                "lane_width_m": LANE_M,
                "target_speed_kmh": 20.0,
                **({"levels": levels} if levels is not None else {}),
            }
        )
    )
    return folder


def groups_of(*folders):
    evaluations, left = read_evaluations(folders)
    groups, more = group_evaluations(evaluations)
    return {(g.method, g.scenario): g for g in groups}, left + more


def test_constant_offsets_aggregate_to_known_answers(tmp_path):
    a = fake_run(tmp_path, "a", seed=0, offsets=[0.1] * 4)
    b = fake_run(tmp_path, "b", seed=1, offsets=[0.3] * 4, departed=[True, False, False, False])
    groups, left = groups_of(a, b)
    assert left == []
    agg = aggregate(groups[("ppo", "curved-traffic")])
    assert agg.mean["rmse_m"] == pytest.approx(0.2) and agg.mean["std_m"] == pytest.approx(0.0)
    assert agg.mean["nrmse"] == pytest.approx(0.2 / LANE_M)
    assert agg.mean["departure_rate"] == pytest.approx(0.125) and agg.per_seed["rmse_m"] == pytest.approx([0.1, 0.3])
    # Seeds are resampled: the interval spans the two seeds' values and holds the mean.
    low, high = agg.ci95["rmse_m"]
    assert low == pytest.approx(0.1) and high == pytest.approx(0.3)
    assert agg.iqm is None  # IQM needs 4 seeds


def test_iqm_from_four_seeds_drops_the_best_and_the_worst(tmp_path):
    folders = [
        fake_run(tmp_path, f"s{seed}", seed=seed, offsets=[offset] * 4)
        for seed, offset in enumerate([0.1, 0.2, 0.3, 1.0])
    ]
    agg = aggregate(groups_of(*folders)[0][("ppo", "curved-traffic")])
    assert agg.mean["rmse_m"] == pytest.approx(0.4) and agg.iqm["rmse_m"] == pytest.approx(0.25)
    assert aggregate(groups_of(*folders[:3])[0][("ppo", "curved-traffic")]).iqm is None


def test_the_vectorised_iqm_is_rliables_row_by_row():
    from rliable.metrics import aggregate_iqm

    rng = np.random.default_rng(3)
    for seeds in (4, 5, 7, 10):
        rows = rng.normal(size=(50, seeds))
        rows[0, 1] = np.nan  # rliable (scipy) propagates a missing value
        expected = np.array([aggregate_iqm(row) for row in rows])
        np.testing.assert_allclose(_iqm(rows), expected, rtol=1e-12)


def test_interval_holds_the_mean_and_shrinks_with_more_trials(tmp_path):
    rng = np.random.default_rng(0)
    widths = []
    for trials in (8, 128):
        folders = [
            fake_run(tmp_path / str(trials), f"s{s}", seed=s, offsets=rng.uniform(0, 0.5, trials)) for s in range(4)
        ]
        agg = aggregate(groups_of(*folders)[0][("ppo", "curved-traffic")])
        low, high = agg.ci95["rmse_m"]
        assert low <= agg.mean["rmse_m"] <= high
        widths.append(high - low)
        assert agg.iqm is not None and agg.iqm_ci95["rmse_m"][0] <= agg.iqm["rmse_m"] <= agg.iqm_ci95["rmse_m"][1]
    assert widths[1] < widths[0] / 2


def test_one_seed_gets_the_interval_over_its_trials(tmp_path):
    agg = aggregate(groups_of(fake_run(tmp_path, "a", offsets=[0.0, 0.0, 1.0, 1.0]))[0][("ppo", "curved-traffic")])
    low, high = agg.ci95["rmse_m"]
    assert 0.0 <= low < agg.mean["rmse_m"] < high <= 1.0


@pytest.mark.parametrize(
    "change, reason",
    [
        ({"budget": "smoke"}, "budget smoke, not quick"),
        ({"seed_base": 5000}, "evaluation seeds from 5000, not 1000000"),
        ({"steps": 4096}, "4096 training steps, not 8192"),
        ({"offsets": [0.1] * 3}, "3 trials, not 2"),
    ],
)
def test_runs_under_another_protocol_are_left_out_with_the_reason(tmp_path, change, reason):
    kept = [fake_run(tmp_path, f"k{s}", seed=s) for s in range(2)] + [fake_run(tmp_path, "pid", method="pid")]
    odd = fake_run(tmp_path, "odd", seed=7, **change)
    groups, left = groups_of(*kept, odd)
    assert groups[("ppo", "curved-traffic")].seeds == [0, 1] and ("pid", "curved-traffic") in groups
    assert len(left) == 1 and reason in left[0].reason and "odd" in left[0].what


def test_a_seed_counted_twice_and_unfinished_runs_are_left_out(tmp_path):
    fake_run(tmp_path, "a", seed=0)
    fake_run(tmp_path, "b", seed=0)
    fake_run(tmp_path, "c", seed=1, state="interrupted")
    folders, unfinished = find_run_folders([tmp_path])
    assert [f.name for f in folders] == ["a", "b"]
    assert "not a finished run (state: interrupted)" in unfinished[0].reason
    groups, left = groups_of(*folders)
    assert groups[("ppo", "curved-traffic")].seeds == [0] and "seed 0 of ppo already counted" in left[0].reason


def test_an_evaluation_from_an_older_lkbench_is_left_out_with_the_command_that_remakes_it(tmp_path):
    old = fake_run(tmp_path, "old")
    fake_run(tmp_path, "old", scenario="night-rain", trained_on="curved-traffic", suffix="-night-rain")
    (old / "eval_episodes.parquet").unlink()
    data = json.loads((old / "eval-night-rain.json").read_text())
    del data["lane_width_m"]
    (old / "eval-night-rain.json").write_text(json.dumps(data))
    evaluations, left = read_evaluations([old])
    assert evaluations == [] and len(left) == 2
    assert f"without eval_episodes.parquet: rerun `lkbench eval {old} --replace`" in left[1].reason
    assert f"without lane_width_m: rerun `lkbench eval {old} --scenario night-rain --replace`" in left[0].reason


def test_failures_that_no_narrower_rate_counts_show_in_the_failure_rate_and_the_end_reasons(tmp_path):
    a = fake_run(
        tmp_path / "runs", "a", seed=0, offsets=[0.1] * 4, ends=["lidar_proximity", "stalled", "duration", "duration"]
    )
    fake_run(tmp_path / "runs", "b", seed=1, offsets=[0.1] * 4, departed=[True, False, False, False])
    older = json.loads((a / "eval.json").read_text())
    del older["failure_rate"]  # an eval.json from before the metric: compare reads the logs, not the file
    (a / "eval.json").write_text(json.dumps(older))
    report = compare([tmp_path / "runs"], tmp_path / "out")
    (agg,) = report.aggregates
    assert agg.per_seed["failure_rate"] == pytest.approx([0.5, 0.25]) and agg.mean["departure_rate"] == 0.125
    assert agg.end_reasons["lidar_proximity"] == 0.125 and agg.end_reasons["lane_departure"] == 0.125
    assert agg.end_reasons["duration"] == pytest.approx(0.625) and sum(agg.end_reasons.values()) == pytest.approx(1)
    (row,) = _markdown_rows((report.out / "end_reasons_curved-traffic.md").read_text())
    assert row[:4] == ["ppo", "curved-traffic", "2", "4"] and row[4:6] == ["-", "-"]  # no collision, no off-road
    assert row[6:9] == ["0.12", "0.12", "0.12"] and row[9] == "0.62" and row[11].startswith("0.38 [")
    summary = (report.out / "summary.md").read_text()
    assert "## How the trials end: trained on `curved-traffic`" in summary and "| Failure rate |" in summary


def test_bad_paths_and_nothing_to_compare_are_input_errors(tmp_path):
    with pytest.raises(CompareInputError, match="no such folder"):
        compare([tmp_path / "missing"], tmp_path / "out")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CompareInputError, match="not a run folder and holds none"):
        compare([tmp_path / "empty"], tmp_path / "out")
    fake_run(tmp_path / "runs", "a", state="running")
    with pytest.raises(CompareInputError, match=r"nothing to compare: .*state: running"):
        compare([tmp_path / "runs"], tmp_path / "out")
    assert not (tmp_path / "out").exists()


def _markdown_rows(text):
    lines = [line for line in text.splitlines() if line.startswith("|")]
    return [[cell.strip() for cell in line.strip("|").split("|")] for line in lines[2:]]


def _full_comparison(tmp_path):
    runs = tmp_path / "runs"
    for method in ("blip-fuseppo", "ppo-pid", "ppo", "blip-fuseppo-linear", "ddpg", "vl-safe"):
        for seed in range(2):
            fake_run(runs, f"{method}-{seed}", method=method, seed=seed, offsets=[0.1 + 0.05 * seed] * 2)
            fake_run(
                runs,
                f"{method}-{seed}",
                method=method,
                seed=seed,
                offsets=[0.4] * 2,
                scenario="night-rain",
                trained_on="curved-traffic",
                suffix="-night-rain",
                departed=[True, False],
            )
    fake_run(runs, "pid-0", method="pid", offsets=[0.01, 0.01], leader=True)
    return compare([runs], tmp_path / "out", command=("lkbench", "compare", "runs", "--out", "out"))


def test_every_table_format_parses_back_to_the_aggregates(tmp_path):
    report = _full_comparison(tmp_path)
    out = report.out
    home = {a.group.method: a for a in report.aggregates if a.group.scenario == "curved-traffic"}
    csv = pd.read_csv(out / "table_curved-traffic.csv")
    measured = csv[csv.source == "measured"].set_index("method")
    assert list(measured.index) == ["blip-fuseppo", "ppo-pid", "ppo", "blip-fuseppo-linear", "ddpg", "vl-safe", "pid"]
    assert measured.loc["ppo", "rmse_m"] == pytest.approx(0.125) and measured.loc["pid", "seeds"] == 1
    assert measured.loc["ddpg", "rmse_m_low"] == pytest.approx(home["ddpg"].ci95["rmse_m"][0])
    paper = csv[csv.source == "paper"]
    # The paper's table: DDPG 0.242 m, VL-SAFE 0.198 m, BLIP-FusePPO 0.110 m.
    assert paper.rmse_m.tolist() == [0.242, 0.198, 0.110]
    assert all("reported by the paper, not measured here" in m for m in paper.method)

    rows = _markdown_rows((out / "table_curved-traffic.md").read_text())
    assert len(rows) == 10 and rows[2][0] == "ppo" and rows[2][3].startswith("0.125 [")
    assert rows[-1][0].startswith("BLIP-FusePPO (reported") and rows[-1][3] == "0.110" and rows[-1][6] == "-"

    tex = (out / "table_curved-traffic.tex").read_text()
    assert tex.count("\\begin{tabular}") == 1 and tex.rstrip().endswith("\\end{table}")
    body = [line for line in tex.splitlines() if line.endswith("\\\\")]
    cells = [line[:-2].split(" & ") for line in body]
    assert len(cells) == 11 and {len(c) for c in cells} == {len(cells[0])}
    assert cells[3][0] == "ppo" and cells[3][3].startswith("0.125") and "blip-fuseppo-linear" in tex

    matrix = _markdown_rows((out / "generalisation_curved-traffic.md").read_text())
    assert matrix[0] == ["blip-fuseppo", "0.125 m / 0.00 / 0.00", "0.400 m / 0.50 / 0.50"] and matrix[-1][-1] == "-"
    general = pd.read_csv(out / "generalisation_curved-traffic.csv")
    assert set(general.scenario) == {"curved-traffic", "night-rain"} and len(general) == 13


def test_an_outside_policys_own_training_steps_neither_set_nor_break_the_protocol(tmp_path):
    def evaluation(method, steps, outside=False):
        return Evaluation(
            tmp_path,
            "",
            method,
            0,
            "quick",
            steps,
            "curved-traffic",
            "curved-traffic",
            20,
            1,
            4.0,
            20.0,
            outside=outside,
        )

    learned = [evaluation("ppo", 8192), evaluation("ddpg", 8192), evaluation("policy:mine", 256, outside=True)]
    groups, left_out = group_evaluations([*learned, evaluation("vl-safe", 4096)])
    assert sorted(g.method for g in groups) == ["ddpg", "policy:mine", "ppo"]
    assert [entry.reason.split(" (")[0] for entry in left_out] == ["4096 training steps, not 8192"]


def test_the_papers_rows_sit_only_beside_the_scenarios_they_can_be_held_against(tmp_path):
    fake_run(tmp_path / "runs", "straight", scenario="straight-clear")
    fake_run(tmp_path / "runs", "reference")
    out = compare([tmp_path / "runs"], tmp_path / "out").out
    assert (pd.read_csv(out / "table_curved-traffic.csv").source == "paper").sum() == 3
    assert pd.read_csv(out / "table_straight-clear.csv").source.tolist() == ["measured"]  # the one run, no paper row
    assert "reported by the paper" not in (out / "table_straight-clear.md").read_text()


def test_the_driving_quality_table_has_the_steering_of_every_log_and_the_headway_of_the_logs_that_hold_it(tmp_path):
    report = _full_comparison(tmp_path)
    table = (report.out / "driving_quality_curved-traffic.md").read_text()
    rows = {row[0].removesuffix(" (reference: oracle)"): row for row in _markdown_rows(table)}
    rate_radps = 0.1 / (STEPS_PER_TRIAL - 1) / 0.1  # the fake steering's ramp, every 0.1 s
    assert rows["ppo"][3].startswith(f"{rate_radps:.3f} [") and rows["pid"][3].startswith(f"{rate_radps:.3f} [")
    assert rows["ppo"][6:] == ["-", "-", "-"]  # logs from before the leader columns
    gap_m, ego_mps, leader_mps = 10.0, 20.0 / 3.6, 4.0
    assert rows["pid"][6] == f"{gap_m / ego_mps:.2f} [{gap_m / ego_mps:.2f}, {gap_m / ego_mps:.2f}]"
    assert rows["pid"][7].startswith("0.000") and rows["pid"][8].startswith(f"{gap_m / (ego_mps - leader_mps):.2f}")
    frame = pd.read_csv(report.out / "driving_quality_curved-traffic.csv").set_index("method")
    assert np.isnan(frame.loc["ddpg", "headway_min_s"]) and frame.loc["pid", "headway_min_s"] == pytest.approx(1.8)
    summary = (report.out / "summary.md").read_text()
    (note,) = [line for line in summary.splitlines() if line.startswith("Headway and time to collision `-`")]
    assert note.startswith("Headway and time to collision `-` for `blip-fuseppo`, `ppo-pid`,") and "`pid" not in note
    assert "lateral jerk" in summary and "![driving quality](driving_quality_curved-traffic.png)" in summary


def test_the_shortest_ttc_over_seeds_is_harmonic_and_one_that_never_closes_in_neither_swamps_it_nor_the_figure(
    tmp_path,
):
    runs = tmp_path / "runs"
    # Seed 0 closes in on its leader at 20 / 3.6 - 4 m/s from 10 m; seed 1's leader drives away: an infinite TTC.
    for seed, leader_mps in ((0, 4.0), (1, 6.0)):
        fake_run(runs, f"ppo-{seed}", seed=seed, offsets=[0.1] * 4, leader=leader_mps)
    fake_run(runs, "pid-0", method="pid", offsets=[0.01] * 4, leader=True)
    report = compare([runs], tmp_path / "out")
    ppo = next(a for a in report.aggregates if a.group.method == "ppo")
    closing_ttc_s = 10.0 / (20.0 / 3.6 - 4.0)
    assert ppo.per_seed["ttc_min_s"] == [pytest.approx(closing_ttc_s), np.inf]
    assert ppo.mean["ttc_min_s"] == pytest.approx(2 * closing_ttc_s)  # 2 / (1 / TTC + 0), not infinite
    assert ppo.ci95["ttc_min_s"][1] == np.inf  # a quarter of the replicates draw seed 1 twice
    data = (report.out / "driving_quality_curved-traffic.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_every_figure_is_written_and_the_summary_links_them(tmp_path):
    report = _full_comparison(tmp_path)
    pngs = sorted(p.name for p in report.written if p.suffix == ".png")
    assert pngs == sorted(
        f"{n}_curved-traffic.png"
        for n in (
            "training_curves",
            "pid_ablation",
            "reward_ablation",
            "steering",
            "safety",
            "generalisation",
            "driving_quality",
        )
    )
    for name in pngs:
        data = (report.out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    summary = (report.out / "summary.md").read_text()
    assert all(f"]({name})" in summary for name in pngs)
    assert "budget `quick`, 8192 training steps, seeds [0, 1], 2 trials" in summary
    assert "lkbench eval" in summary and "lkbench run --method ddpg" in summary
    assert not list(report.out.glob("*.tmp*"))


def test_the_wall_time_table_leaves_out_runs_whose_earlier_parts_went_untimed(tmp_path):
    fake_run(tmp_path / "runs", "a", seed=0)
    fake_run(tmp_path / "runs", "b", seed=1)
    resumed_by_older_lkbench = {"state": "complete", "wall_s": 3.0, "resumed_from_step": 4096}
    (tmp_path / "runs" / "b" / "status.json").write_text(json.dumps(resumed_by_older_lkbench))
    summary = (compare([tmp_path / "runs"], tmp_path / "out").out / "summary.md").read_text()
    assert "| ppo | 2 | 1 | 12 | 0 | 12 |" in summary
    assert "1 run(s) not timed: an older lkbench resumed them" in summary


def test_the_summary_counts_the_runs_on_each_machine_and_those_whose_parts_went_unrecorded_or_undetailed(tmp_path):
    amd = {"platform": "Linux", "processor": "AMD EPYC", "kernels": "AVX2", "cpus": 2, "torch_threads": 1}
    xeon = {**amd, "processor": "Intel Xeon", "kernels": "AVX512", "native_bf16": True}
    archless = {"platform": "Linux", "processor": "x86_64", "cpus": 2, "torch_threads": 1}  # an older record
    for seed, machines in enumerate(([amd], [amd, xeon], [archless, amd])):
        folder = fake_run(tmp_path / "runs", f"r{seed}", seed=seed)
        (folder / "status.json").write_text(json.dumps({"state": "complete", "wall_s": 1.0, "machines": machines}))
    older = fake_run(tmp_path / "runs", "r3", seed=3)  # resumed by an lkbench that kept no machines
    (older / "status.json").write_text(json.dumps({"state": "complete", "wall_s": 1.0, "resumed_from_step": 64}))
    config = yaml.safe_load((older / "config.yaml").read_text())
    (older / "config.yaml").write_text(yaml.safe_dump({**config, "machine": xeon}))
    summary = (compare([tmp_path / "runs"], tmp_path / "out").out / "summary.md").read_text()
    assert "- AMD EPYC, AVX2 kernels, 2 CPUs, 1 torch thread(s), Linux: 3 run(s)" in summary
    assert "- x86_64 (CPU model not recorded), 2 CPUs, 1 torch thread(s), Linux: 1 run(s)" in summary
    assert "- Intel Xeon, AVX512 kernels, native bf16, 2 CPUs, 1 torch thread(s), Linux: 2 run(s)" in summary
    assert "1 run(s) worked on more than one machine." in summary
    assert "1 run(s) resumed after a part whose record names no CPU model: whether they moved" in summary
    assert "1 run(s) resumed by an older lkbench: only the machine of their first part is recorded." in summary


def test_the_rerun_command_pins_the_precision_that_auto_chose():
    run = ("lkbench", "run", "--method", "ppo", "--seed", "0")
    assert rerun_command({"command": list(run), "method_settings": {"precision": "fp32"}}) == (
        *run,
        "--set",
        "precision=fp32",
    )
    pinned = (*run, "--set", "precision=bf16")
    assert rerun_command({"command": list(pinned), "method_settings": {"precision": "bf16"}}) == pinned
    classical = ("lkbench", "run", "--method", "pid")
    assert rerun_command({"command": list(classical), "method_settings": {"lookahead_m": 8.0}}) == classical
    assert rerun_command({}) == ()


def test_cli_compare_json_and_exit_codes(tmp_path):
    fake_run(tmp_path / "runs", "a", seed=0)
    fake_run(tmp_path / "runs", "b", seed=1, budget="smoke")

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "lkbench.cli", "compare", *args], capture_output=True, text=True)

    done = cli(str(tmp_path / "runs"), "--out", str(tmp_path / "out"), "--json")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert {"out", "groups", "left_out", "written"} <= set(report)
    assert report["groups"][0]["seeds"] == [0] and "budget smoke, not quick" in report["left_out"][0]["reason"]
    bad = cli(str(tmp_path / "nope"), "--out", str(tmp_path / "out"))
    assert bad.returncode == 2 and "no such folder" in bad.stderr and "Traceback" not in bad.stderr


def test_compare_reads_real_run_folders(tmp_path):
    from lkbench.plan import plan_run
    from lkbench.protocol import evaluate_run
    from lkbench.runner import execute_run
    from lkbench.scenario import scenario_from_dict

    torch.set_num_threads(1)
    tiny = scenario_from_dict(
        {
            "name": "tiny",
            "road": {"segments": [{"straight": {"length_m": 60}}]},
            "traffic": {"vehicles": 1},
            "episode": {"duration_s": 3.0},
            "lidar": {"beams": 30},
        }
    )
    for method, seed in (("ppo", 0), ("ppo", 1), ("pid", 0)):
        plan = plan_run(
            method,
            tiny,
            steps=32,
            seed=seed,
            device="cpu",
            eval_trials=2,
            overrides=["n_steps=32", "batch_size=32", "n_epochs=1"] if method == "ppo" else [],
        )
        execute_run(plan, tmp_path / "runs" / f"{method}-{seed}", show_progress=False)
    evaluate_run(tmp_path / "runs" / "ppo-0", trials=1, other=scenario_from_dict({**tiny.to_dict(), "name": "tiny-b"}))
    report = compare([tmp_path / "runs"], tmp_path / "out")
    found = {(a.group.method, a.group.scenario): a.group.seeds for a in report.aggregates}
    assert found == {("ppo", "tiny"): [0, 1], ("pid", "tiny"): [0], ("ppo", "tiny-b"): [0]} and report.left_out == []
    assert (tmp_path / "out" / "generalisation_tiny.png").is_file()


def test_the_reference_rows_are_labelled_oracle_and_sensors_where_people_read_them(tmp_path):
    runs = tmp_path / "runs"
    fake_run(runs, "ppo-0", offsets=[0.1, 0.1])
    fake_run(runs, "pid-0", method="pid", offsets=[0.01, 0.01])
    fake_run(runs, "pid-sensors-0", method="pid-sensors", steps=0, offsets=[0.03, 0.03])
    report = compare([runs], tmp_path / "out")
    rows = [row[0] for row in _markdown_rows((report.out / "table_curved-traffic.md").read_text())]
    assert rows[:3] == ["ppo", "pid (reference: oracle)", "pid-sensors (reference: sensors)"]
    assert "pid-sensors (reference: sensors)" in (report.out / "table_curved-traffic.tex").read_text()
    ends = [row[0] for row in _markdown_rows((report.out / "end_reasons_curved-traffic.md").read_text())]
    assert ends == rows[:3]
    csv = pd.read_csv(report.out / "table_curved-traffic.csv")
    assert csv[csv.source == "measured"].method.tolist() == ["ppo", "pid", "pid-sensors"]  # plain names for machines
    summary = (report.out / "summary.md").read_text()
    assert "Reference `oracle` (`pid`): steers and follows on the simulator's ground truth" in summary
    assert "Reference `sensors` (`pid-sensors`): sees only what the learners see" in summary
    assert "- `pid-sensors (reference: sensors)`: budget `quick`, no training" in summary


def test_where_in_the_lane_each_method_drives_is_shown_by_start_lane_with_known_answers(tmp_path):
    runs = tmp_path / "runs"
    for seed, shift in ((0, 0.0), (1, 0.1)):
        fake_run(runs, f"ppo-{seed}", seed=seed, offsets=[-0.2 + shift, 0.3, 0.5], conditions={"start_lane": [0, 1, 1]})
    fake_run(runs, "pid-0", method="pid", offsets=[0.01, 0.01, 0.01])  # an older log: no start lane
    compare([runs], tmp_path / "out")
    frame = pd.read_csv(tmp_path / "out" / "lanes_curved-traffic.csv")
    assert frame[["method", "start_lane", "seeds", "trials"]].values.tolist() == [["ppo", 0, 2, 2], ["ppo", 1, 2, 4]]
    np.testing.assert_allclose(frame["mean_offset_m"], [-0.15, 0.4])
    np.testing.assert_allclose(frame[["mean_offset_m_low", "mean_offset_m_high"]], [[-0.2, -0.1], [0.4, 0.4]])
    np.testing.assert_allclose(frame["rmse_m"], [0.15, np.sqrt((0.3**2 + 0.5**2) / 2)])
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "| ppo | 0 | 2 | 2 | -0.150 [-0.200, -0.100] | 0.150 |" in summary
    assert "Not shown: `pid (reference: oracle)`, whose logs were written before the start lane was logged." in summary


def _log_with_terms(folder, headway):
    """Rewrite ``folder``'s train.csv as an lkbench that logs end reasons and reward terms writes it."""
    log = pd.read_csv(folder / "train.csv")
    log["end_reason"] = ["lidar_proximity", "duration"] * (len(log) // 2)
    for term in ("lane", "center", "speed", "lidar"):
        log[f"mean_{term}_term"] = 0.5
    log["mean_headway_term"] = -0.1 if headway else np.nan
    log.to_csv(folder / "train.csv", index=False)


def test_the_reward_terms_during_training_are_drawn_from_the_logs_that_hold_them(tmp_path, monkeypatch):
    from lkbench import plots

    runs = tmp_path / "runs"
    _log_with_terms(fake_run(runs, "ppo-0", seed=0), headway=False)
    _log_with_terms(fake_run(runs, "ppo-1", seed=1), headway=False)
    fake_run(runs, "ddpg-0", method="ddpg")  # an older log: left out of the figure
    drawn = {}
    real = plots._curve_panels

    def capture(logs, panels, *args):
        drawn.update(logs=logs, panels=panels)
        real(logs, panels, *args)

    monkeypatch.setattr(plots, "_curve_panels", capture)
    report = compare([runs], tmp_path / "out")
    assert (report.out / "reward_terms_curved-traffic.png").read_bytes()[:4] == b"\x89PNG"
    assert "![reward terms](reward_terms_curved-traffic.png)" in (report.out / "summary.md").read_text()
    assert list(drawn["logs"]) == ["ppo"] and len(drawn["logs"]["ppo"]) == 2
    # No reward here has the headway term: no panel for it; half the episodes failed.
    assert list(drawn["panels"]) == [f"mean_{t}_term" for t in ("lane", "center", "speed", "lidar")] + ["failed"]
    assert drawn["logs"]["ppo"][0]["failed"].mean() == pytest.approx(0.5)
