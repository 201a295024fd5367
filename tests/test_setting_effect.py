"""`lkbench compare`'s table of a setting's effect: a method learned with CAPS or the headway reward beside itself
learned without, with known answers from constant offsets; nothing without a pair."""

import math

import numpy as np
import pandas as pd
import pytest

from lkbench import setting_effect
from lkbench.aggregate import Aggregate, shown_method
from lkbench.compare import compare
from lkbench.report import write_report
from lkbench.tables import put_against
from tests.test_compare import _markdown_rows, fake_run

CAPS = {"method_settings": {"caps_temporal": 0.1, "caps_spatial": 0.1}}
HEADWAY = {"scenario": {"reward": {"headway": {"min_s": 1.5, "weight": 0.3}}}}


def test_a_method_with_a_setting_is_set_beside_itself_without_it(tmp_path):
    runs = tmp_path / "runs"
    for seed in (0, 1):
        fake_run(runs, f"ppo-{seed}", seed=seed, offsets=[0.2] * 4, departed=[True, False, False, False])
        fake_run(runs, f"ppo-caps-{seed}", seed=seed, offsets=[0.1] * 4, config=CAPS, leader=True)
        fake_run(runs, f"ppo-caps-{seed}", seed=seed, offsets=[0.3] * 4, config=CAPS, scenario="fog", suffix="-fog")
    fake_run(runs, "ppo-headway-0", offsets=[0.2] * 4, config=HEADWAY)
    # Another method without a plain run of its own, and a classical reference: no row for either.
    fake_run(runs, "ddpg-caps-0", method="ddpg", offsets=[0.2] * 4, config=CAPS)
    fake_run(runs, "pid", method="pid", offsets=[0.05] * 4)
    report = compare([runs], tmp_path / "out")
    frame = pd.read_csv(report.out / "setting_effect_curved-traffic.csv")
    assert list(zip(frame.with_setting, frame.scenario)) == [
        ("ppo (CAPS temporal 0.1, spatial 0.1)", "curved-traffic"),
        ("ppo (headway reward 1.5 s)", "curved-traffic"),
    ]
    caps = frame.iloc[0]
    assert (caps.method, caps.seeds_without, caps.seeds_with, caps.trials) == ("ppo", 2, 2, 4)
    # Constant offsets: each side's RMSE is the same in every bootstrap replicate, and so is their difference.
    assert (caps.rmse_m_without, caps.rmse_m_with, caps.rmse_m_difference) == pytest.approx((0.2, 0.1, -0.1))
    assert (caps.rmse_m_difference_low, caps.rmse_m_difference_high) == pytest.approx((-0.1, -0.1))
    assert caps.rmse_m_verdict == "better"
    # A quarter of the trials without the setting fail, none with it: the interval holds 0 on 2 x 4 trials.
    assert caps.failure_rate_difference == pytest.approx(-0.25) and caps.failure_rate_verdict == "not separated"
    # The runs without the setting logged no leader: no headway figure to set against, said as `-`.
    assert pd.isna(caps.headway_under_1s_share_without) and caps.headway_under_1s_share_verdict == "-"
    headway = frame.iloc[1]
    assert (headway.seeds_without, headway.seeds_with, headway.rmse_m_verdict) == (2, 1, "not separated")
    assert headway.rmse_m_difference == pytest.approx(0.0)
    rows = _markdown_rows((report.out / "setting_effect_curved-traffic.md").read_text())
    assert rows[0][:7] == [
        "ppo (CAPS temporal 0.1, spatial 0.1)",
        "curved-traffic (trained on)",
        "2 / 2",
        "4",
        "0.200 [0.200, 0.200]",
        "0.100 [0.100, 0.100]",
        "-0.100 [-0.100, -0.100]",
    ]
    summary = (report.out / "summary.md").read_text()
    assert "## With a setting against without it: trained on `curved-traffic`" in summary
    # Fog was driven only with CAPS: nothing to set it against, so no row for it.
    assert "fog" not in set(frame.scenario)
    page = write_report(report.out).read_text()
    assert 'id="curved-traffic-setting-effect"' in page and "<th>RMSE (m), with it</th>" in page
    assert ">-0.100 [-0.100, -0.100]</td>" in page


def test_without_a_setting_there_is_nothing_to_set_side_by_side(tmp_path):
    fake_run(tmp_path / "runs", "ppo", offsets=[0.1] * 2)
    report = compare([tmp_path / "runs"], tmp_path / "out")
    assert not list(report.out.glob("setting_effect_*"))
    assert "With a setting against" not in (report.out / "summary.md").read_text()
    frame = setting_effect.setting_effect_frame([])
    assert frame.empty
    assert list(frame.columns[:5]) == ["trained_on", "scenario", "levels", "method", "with_setting"]


def _smoothness(per_seed: list[float], draw: float) -> Aggregate:
    """An aggregate of one metric whose replicates are all ``draw``; its mean is ``per_seed``'s, NaN with a NaN."""
    mean = float(sum(per_seed) / len(per_seed))
    return Aggregate(
        group=None,  # type: ignore[arg-type]  # put_against reads only the means and the replicates
        mean={"sm": mean},
        ci95={"sm": (draw, draw)},
        per_seed={"sm": per_seed},
        mean_draws={"sm": np.full(100, draw)},
    )


def test_a_side_without_a_mean_gives_no_verdict_though_its_other_seeds_have_replicates():
    # Seed 1 without the setting has no value (every trial too short for a smoothness window): the mean over
    # seeds is NaN, while the replicates, from the seeds that have one, are not.
    with_setting = _smoothness([0.01, 0.01], draw=0.01)
    row: dict = {}
    put_against(row, "sm", ("without", "with"), _smoothness([0.02, math.nan], draw=0.02), with_setting)
    assert all(math.isnan(row[f"sm_difference{end}"]) for end in ("", "_low", "_high"))
    assert row["sm_verdict"] == "-"
    put_against(row, "sm", ("without", "with"), _smoothness([0.02, 0.02], draw=0.02), with_setting)
    assert row["sm_difference"] == pytest.approx(-0.01) and row["sm_difference_low"] == pytest.approx(-0.01)
    assert row["sm_verdict"] == "better"


def test_the_pid_features_speed_offset_is_a_setting_of_its_own_for_the_methods_that_observe_it(tmp_path):
    runs = tmp_path / "runs"
    speed = {"scenario": {"pid": {"speed_target_kmh": 20}}}
    fake_run(runs, "plain", method="ppo-pid", offsets=[0.2] * 4)
    fake_run(runs, "headway", method="ppo-pid", offsets=[0.2] * 4, config=HEADWAY)
    fake_run(
        runs,
        "headway-speed",
        method="ppo-pid",
        offsets=[0.1] * 4,
        config={"scenario": {**HEADWAY["scenario"], **speed["scenario"]}},
    )
    report = compare([runs], tmp_path / "out")
    assert report.left_out == []  # the two headway runs are two groups, not one seed 0 counted twice
    frame = pd.read_csv(report.out / "setting_effect_curved-traffic.csv")
    assert list(frame.with_setting) == [
        "ppo-pid (headway reward 1.5 s)",
        "ppo-pid (headway reward 1.5 s) (PID speed offset at 20 km/h)",
    ]
    assert list(frame.rmse_m_difference) == pytest.approx([0.0, -0.1])
    # ppo does not observe the PID feature: the offset changes nothing it sees, and its name does not show it.
    assert shown_method("ppo", speed) == "ppo" and shown_method("ppo-pid", speed).endswith(
        "(PID speed offset at 20 km/h)"
    )
