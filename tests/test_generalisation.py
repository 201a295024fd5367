"""The generalisation protocol in `lkbench compare`: the gap between training and test levels with its paired
interval, the test levels by condition, the figure against the number of training levels; hand-made logs with
known answers, then real runs on a family."""

import numpy as np
import pandas as pd
import pytest

from lkbench import generalisation
from lkbench.compare import compare
from lkbench.report import write_report
from tests.test_compare import _markdown_rows, fake_run

FAMILY = "fam"
ON_TRAINING = f"{FAMILY} (training levels)"
# Eight test levels: (lighting, weather, marking wear); wear on both sides of the bins' edges.
LEVELS = [
    ("day", "clear", 0.1),
    ("day", "clear", 0.249),
    ("day", "clear", 0.25),
    ("night", "fog", 0.5),
    ("night", "fog", 0.8),
    ("night", "fog", 0.7),
    ("dusk", "rain", 0.3),
    ("day", "fog", 0.0),
]
CONDITIONS = {key: [level[i] for level in LEVELS] for i, key in enumerate(("lighting", "weather", "marking_wear"))}


def family_run(root, name, seed, train_levels, test_offsets, training_offsets=None, method="ppo", **test):
    """A run trained on the family: its evaluation on the test levels (``test_offsets``, ``test`` for
    :func:`fake_run`), and with ``training_offsets`` one on its training levels."""
    kwargs = {"method": method, "seed": seed, "train_levels": train_levels}
    folder = fake_run(root, name, offsets=test_offsets, scenario=FAMILY, levels="test", **kwargs, **test)
    if training_offsets is not None:
        fake_run(
            root,
            name,
            offsets=training_offsets,
            scenario=ON_TRAINING,
            trained_on=FAMILY,
            suffix=f"-{FAMILY}-training-levels",
            levels="training",
            **kwargs,
        )
    return folder


def test_the_gap_is_test_minus_training_over_the_same_seeds(tmp_path):
    runs = tmp_path / "runs"
    departed = [True, False, False, False]
    family_run(runs, "a", 0, 10, [0.3] * 4, [0.1] * 4, departed=departed)
    family_run(runs, "b", 1, 10, [0.5] * 4, [0.2] * 4)
    family_run(runs, "pid", 0, 10, [0.05] * 4, method="pid")  # never driven on its training levels
    report = compare([runs], tmp_path / "out")
    frame = pd.read_csv(report.out / f"generalisation_gap_{FAMILY}.csv", dtype={"train_levels": str}).set_index(
        "method"
    )
    ppo = frame.loc["ppo (10 training levels)"]
    assert ppo.rmse_m_test == pytest.approx(0.4) and ppo.rmse_m_training == pytest.approx(0.15)
    assert ppo.rmse_m_gap == pytest.approx(0.25) and ppo.failure_rate_gap == pytest.approx(0.125)
    # Each seed's own gap is 0.2 and 0.3 m, and the bootstrap draws the same seeds for both evaluations: the
    # interval is theirs (drawn apart, the seeds' test and training values would reach 0.1 and 0.4).
    assert (ppo.rmse_m_gap_low, ppo.rmse_m_gap_high) == pytest.approx((0.2, 0.3))
    assert (ppo.seeds, ppo.gap_seeds, ppo.train_levels, ppo.base_method) == (2, 2, "10", "ppo")
    assert np.isnan(frame.loc["pid (10 training levels)", "rmse_m_gap"])
    # The command that remakes an evaluation on the training levels asks for them, not for a scenario by that name.
    assert f"lkbench eval {runs / 'a'} --levels training --trials 4" in (report.out / "summary.md").read_text()
    rows = {row[0]: row for row in _markdown_rows((report.out / f"generalisation_gap_{FAMILY}.md").read_text())}
    assert rows["ppo (10 training levels)"][1:7] == [
        "10",
        "2",
        "4 / 4",
        "0.150 [0.100, 0.200]",
        "0.400 [0.300, 0.500]",
        "+0.250 [+0.200, +0.300]",
    ]
    assert rows["pid (10 training levels)"][3:7] == ["- / 4", "-", "0.050 [0.050, 0.050]", "-"]
    summary = (report.out / "summary.md").read_text()
    assert f"## Generalisation to unseen levels: trained on `{FAMILY}`" in summary
    assert "Not evaluated on their training levels (gap `-`): `pid (10 training levels)`." in summary
    assert "over the seeds, drawn alike for a run's two evaluations" in summary


def test_the_test_levels_by_condition_count_every_trial_once_and_fail_as_their_trials_do(tmp_path):
    runs = tmp_path / "runs"
    offsets = [0.1, 0.1, 0.2, 0.4, 0.4, 0.4, 0.3, 0.0]
    departed = [False] * 4 + [True, False, False, False]
    family_run(runs, "a", 0, None, offsets, departed=departed, conditions=CONDITIONS)
    family_run(runs, "b", 1, None, offsets, departed=[False] * 3 + [True] * 3 + [False] * 2, conditions=CONDITIONS)
    report = compare([runs], tmp_path / "out")
    frame = pd.read_csv(report.out / f"conditions_{FAMILY}.csv")
    assert frame.trials.sum() == len(LEVELS) and set(frame.seeds) == {2}
    cells = frame.set_index(["lighting", "weather", "marking_wear"])
    # Night fog on worn paint: three levels; seed 0 fails one, seed 1 all three.
    worn_fog = cells.loc[("night", "fog", ">= 0.5")]
    assert worn_fog.trials == 3 and worn_fog.failure_rate == pytest.approx((1 / 3 + 1) / 2)
    assert worn_fog.rmse_m == pytest.approx(0.4)
    # 0.249 is below the first edge, 0.25 on it: RMSE over the pooled steps of each cell's trials.
    assert cells.loc[("day", "clear", "< 0.25")].trials == 2 and cells.loc[("day", "clear", "0.25-0.5")].trials == 1
    assert cells.loc[("day", "clear", "0.25-0.5")].rmse_m == pytest.approx(0.2)
    assert list(frame.lighting) == ["day", "day", "day", "dusk", "night"]  # the conditions' own order
    rows = _markdown_rows((report.out / f"conditions_{FAMILY}.md").read_text())
    assert ["ppo", "night", "fog", ">= 0.5", "2", "3", "0.400", "0.67"] in rows
    png = (report.out / f"conditions_{FAMILY}.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    summary = (report.out / "summary.md").read_text()
    assert f"![test levels by condition](conditions_{FAMILY}.png)" in summary and "Not broken down" not in summary


def test_the_figure_against_training_levels_needs_two_counts(tmp_path):
    runs = tmp_path / "runs"
    family_run(runs, "ppo-1", 0, 1, [0.5] * 2, [0.1] * 2)
    family_run(runs, "pid", 0, None, [0.05] * 2, [0.05] * 2, method="pid")
    one = compare([runs], tmp_path / "one")
    assert not (one.out / f"training_levels_{FAMILY}.png").exists()
    assert (
        "- `training_levels` not drawn: needs a method's runs on two or more counts"
        in (one.out / "summary.md").read_text()
    )
    family_run(runs, "ppo-all", 0, None, [0.2] * 2, [0.15] * 2)
    family_run(runs, "ppo-10", 0, 10, [0.3] * 2, [0.1] * 2)
    two = compare([runs], tmp_path / "two")
    assert (two.out / f"training_levels_{FAMILY}.png") in two.written
    assert f"![training levels](training_levels_{FAMILY}.png)" in (two.out / "summary.md").read_text()
    frame = pd.read_csv(two.out / f"generalisation_gap_{FAMILY}.csv", dtype={"train_levels": str})
    assert list(zip(frame.base_method, frame.train_levels)) == [
        ("ppo", "1"),
        ("ppo", "10"),
        ("ppo", "all"),
        ("pid", "all"),
    ]
    # The matrix of scenarios driven lists the counts in the same order (a set's order before).
    matrix = [row[0] for row in _markdown_rows((two.out / f"generalisation_{FAMILY}.md").read_text())]
    assert matrix.index("ppo (1 training level)") < matrix.index("ppo (10 training levels)")


def test_logs_without_the_conditions_are_named_instead_of_broken_down(tmp_path):
    runs = tmp_path / "runs"
    family_run(runs, "old", 0, None, [0.1] * len(LEVELS), [0.1] * len(LEVELS))
    old_only = compare([runs], tmp_path / "old")
    assert not (old_only.out / f"conditions_{FAMILY}.csv").exists()
    note = "- Not broken down: `ppo`: their test levels' episode logs were written before they held each trial's"
    assert note in (old_only.out / "summary.md").read_text()
    family_run(runs, "new", 0, None, [0.1] * len(LEVELS), method="pid", conditions=CONDITIONS)
    mixed = compare([runs], tmp_path / "mixed")
    assert set(pd.read_csv(mixed.out / f"conditions_{FAMILY}.csv").method) == {"pid"}
    assert note in (mixed.out / "summary.md").read_text()


def test_real_runs_on_a_family_give_the_gap_the_conditions_and_the_figure(tmp_path):
    from lkbench.plan import plan_run
    from lkbench.protocol import evaluate_run
    from lkbench.runner import execute_run
    from lkbench.scenario import load_scenario

    family = load_scenario("procedural-family")
    for levels in (1, None):
        short = ["scenario.episode.duration_s=2"]
        plan = plan_run("pid", family, seed=0, eval_trials=3, overrides=short, train_levels=levels)
        run = tmp_path / "runs" / f"pid-{levels}"
        execute_run(plan, run, show_progress=False)
        evaluate_run(run, trials=3, on_training_levels=True)
    report = compare([tmp_path / "runs"], tmp_path / "out")
    assert report.left_out == []
    gap = pd.read_csv(report.out / "generalisation_gap_procedural-family.csv", dtype={"train_levels": str})
    assert list(gap.method) == ["pid (1 training level)", "pid"] and list(gap.train_levels) == ["1", "all"]
    assert gap.rmse_m_gap.tolist() == pytest.approx((gap.rmse_m_test - gap.rmse_m_training).tolist())  # one seed
    conditions = pd.read_csv(report.out / "conditions_procedural-family.csv")
    assert conditions.groupby("method").trials.sum().to_dict() == {"pid": 3, "pid (1 training level)": 3}
    assert (report.out / "training_levels_procedural-family.png").is_file()
    matrix = (report.out / "generalisation_procedural-family.md").read_text().splitlines()[0]
    # the family's own column holds its test levels: not to be read as the levels it trained on
    assert "| procedural-family (test levels) |" in matrix and "(trained on)" not in matrix


def test_a_plain_scenario_trained_on_is_marked_so_and_a_family_its_test_levels():
    from lkbench.levels import driven_on_note, evaluated_on_label

    plain = ["curved-traffic", "night-rain"]
    assert evaluated_on_label("curved-traffic", "curved-traffic", plain) == "curved-traffic (trained on)"
    assert evaluated_on_label("night-rain", "curved-traffic", plain) == "night-rain"
    family = [FAMILY, "night-rain", ON_TRAINING]
    assert evaluated_on_label(FAMILY, FAMILY, family) == f"{FAMILY} (test levels)"
    assert evaluated_on_label(ON_TRAINING, FAMILY, family) == ON_TRAINING
    # the report's headings say the same in words
    assert driven_on_note("curved-traffic", "curved-traffic", plain) == "the scenario trained on"
    assert driven_on_note("night-rain", "curved-traffic", plain) == "another scenario"
    assert driven_on_note(FAMILY, FAMILY, family) == "its test levels, which no training drew"
    assert driven_on_note(ON_TRAINING, FAMILY, family) == "the levels trained on"


def test_a_method_trained_on_the_family_is_set_beside_itself_trained_on_one_scenario(tmp_path):
    family, one = tmp_path / "family", tmp_path / "one"
    for seed in (0, 1):
        run = family_run(family, f"ppo-{seed}", seed, None, [0.2] * 4)
        fake_run(family, run.name, seed=seed, offsets=[0.3] * 4, trained_on=FAMILY, suffix="-curved-traffic")
        fake_run(family, run.name, seed=seed, offsets=[0.3] * 2, scenario="fog", trained_on=FAMILY, suffix="-fog")
    for seed in (0, 1, 2):
        fake_run(one, f"ppo-{seed}", seed=seed, offsets=[0.1] * 4, departed=[True, True, False, False])
        # Driven on the family's test levels too: a row of its own, and still not a family trained on.
        on_family = {"scenario": FAMILY, "trained_on": "curved-traffic", "suffix": f"-{FAMILY}", "levels": "test"}
        fake_run(one, f"ppo-{seed}", seed=seed, offsets=[0.6] * 4, **on_family)
        fake_run(
            one, f"ppo-{seed}", seed=seed, offsets=[0.5] * 4, scenario="fog", trained_on="curved-traffic", suffix="-fog"
        )
    # A classical reference drives alike whatever it "trained on": no row of its own.
    fake_run(family, "pid", method="pid", offsets=[0.05] * 4, trained_on=FAMILY, suffix="-curved-traffic")
    fake_run(one, "pid", method="pid", offsets=[0.05] * 4)
    report = compare([family, one], tmp_path / "out")
    frame = pd.read_csv(report.out / f"family_against_one_{FAMILY}.csv")
    assert list(zip(frame.method, frame.scenario)) == [("ppo", "curved-traffic"), ("ppo", FAMILY)]
    assert frame.rmse_m_difference[1] == pytest.approx(-0.4) and frame.rmse_m_verdict[1] == "better"
    row = frame.iloc[0]
    assert (row.seeds_family, row.seeds_one, row.trials) == (2, 3, 4)
    # Constant offsets: each side's RMSE is the same in every bootstrap replicate, and so is their difference.
    assert (row.rmse_m_one, row.rmse_m_family, row.rmse_m_difference) == pytest.approx((0.1, 0.3, 0.2))
    assert (row.rmse_m_difference_low, row.rmse_m_difference_high) == pytest.approx((0.2, 0.2))
    assert row.rmse_m_verdict == "worse"
    # Half of the one-scenario trials fail, none on the family: a gain whose interval stays below 0.
    assert row.failure_rate_difference == pytest.approx(-0.5) and row.failure_rate_difference_high < 0
    assert row.failure_rate_verdict == "better"
    summary = (report.out / "summary.md").read_text()
    assert f"## Trained on `{FAMILY}` against trained on one scenario (`curved-traffic`)" in summary
    rows = _markdown_rows((report.out / f"family_against_one_{FAMILY}.md").read_text())
    assert rows[0][:8] == ["ppo", "curved-traffic", "2 / 3", "4", "0.100 [0.100, 0.100]", "0.300 [0.300, 0.300]"] + [
        "+0.200 [+0.200, +0.200]",
        "worse",
    ]
    page = write_report(report.out).read_text()
    assert f'id="{FAMILY}-against-one"' in page and "<h4>Driven on <code>curved-traffic</code>" in page
    # Each metric's part named, in the metric's own format, a difference signed.
    assert "<th>RMSE (m), difference</th>" in page and ">+0.200 [+0.200, +0.200]</td>" in page
    # Fog was driven for 2 trials after the family and 4 after the one scenario: not set side by side, and said.
    assert (
        "- `ppo` on `fog`: trained on `fam` 2 trials from seed 1000000, on `curved-traffic` 4 from 1000000" in summary
    )


def test_without_a_family_and_a_scenario_trained_on_there_is_nothing_to_set_side_by_side(tmp_path):
    fake_run(tmp_path / "runs", "ppo", offsets=[0.1] * 2)
    family_run(tmp_path / "runs", "fam-ppo", 0, None, [0.2] * 2, method="ddpg")
    report = compare([tmp_path / "runs"], tmp_path / "out")
    assert not list(report.out.glob("family_against_one_*"))
    assert "against trained on" not in (report.out / "summary.md").read_text()
    # With no pair the frame still has its columns, so that its users group it as any other.
    frame, left_out = generalisation.family_against_one_frame([])
    assert frame.empty and left_out == []
    assert list(frame.columns[:4]) == ["family", "one_scenario", "scenario", "method"]
