"""The paper's findings checked by `lkbench compare`: known verdicts on synthetic run folders whose
trials drive at constant offsets, the interval of a difference, and the summary's section."""

import json

import pandas as pd
import pytest
import yaml

from lkbench.aggregate import aggregate
from lkbench.claims import LEARNED_CAPTIONS, PAPER_CLAIMS, Claim, check_claims, claims_markdown
from lkbench.compare import compare
from tests.test_compare import _markdown_rows, fake_run, groups_of

RMSE = Claim("test", "a beats b", "blip-fuseppo", "vl-safe", "rmse_m")


def _home(tmp_path, offsets_by_method):
    folders = [
        fake_run(tmp_path, f"{method}-{seed}", method=method, seed=seed, offsets=offsets)
        for method, by_seed in offsets_by_method.items()
        for seed, offsets in enumerate(by_seed)
    ]
    groups, left = groups_of(*folders)
    assert left == []
    return [aggregate(g) for g in groups.values()]


def test_a_clear_difference_holds_with_its_interval(tmp_path):
    home = _home(tmp_path, {"blip-fuseppo": [[0.1, 0.1], [0.12, 0.12]], "vl-safe": [[0.3, 0.3], [0.34, 0.34]]})
    (check,) = check_claims(home, (RMSE,))
    assert check.verdict == "holds" and check.seeds == (2, 2)
    assert check.better_mean == pytest.approx(0.11) and check.worse_mean == pytest.approx(0.32)
    assert check.difference == pytest.approx(0.21)
    # Seeds resampled: the difference lies between the extreme pairs of seeds, 0.30 - 0.12 and 0.34 - 0.10.
    low, high = check.interval
    assert 0.18 - 1e-9 <= low <= 0.21 <= high <= 0.24 + 1e-9
    assert check.iqm_verdict is None and check.shown_iqm_difference == "-"  # IQM needs 4 seeds a side


def test_the_iqm_check_from_four_seeds_a_side(tmp_path):
    clear = _home(tmp_path / "c", {"blip-fuseppo": [[0.1] * 2, [0.11] * 2] * 2, "vl-safe": [[0.3] * 2, [0.31] * 2] * 2})
    (check,) = check_claims(clear, (RMSE,))
    assert check.verdict == "holds" and check.iqm_verdict == "holds" and check.seeds == (4, 4)
    assert check.better_iqm == pytest.approx(0.105) and check.worse_iqm == pytest.approx(0.305)
    assert check.iqm_difference == pytest.approx(0.2) and 0.19 - 1e-9 <= check.iqm_interval[0] <= 0.2
    # One outlying seed moves the mean, not the IQM (the middle two of four seeds): 0.3325 against 0.315.
    outlier = {"blip-fuseppo": [[0.1] * 2, [0.11] * 2, [0.12] * 2, [1.0] * 2], "vl-safe": [[0.3] * 2] * 4}
    (check,) = check_claims(_home(tmp_path / "o", outlier), (RMSE,))
    assert check.difference == pytest.approx(0.3 - 0.3325) and check.iqm_difference == pytest.approx(0.3 - 0.115)
    assert check.iqm_interval[0] <= check.iqm_difference <= check.iqm_interval[1] <= 0.3 - 0.1 + 1e-9
    (row,) = _markdown_rows(claims_markdown([check]))
    assert row[6].startswith("+0.185 [") and row[7] == check.iqm_verdict


def test_reversed_and_not_separated(tmp_path):
    reversed_home = _home(tmp_path / "r", {"blip-fuseppo": [[0.3] * 2, [0.3] * 2], "vl-safe": [[0.1] * 2, [0.1] * 2]})
    assert check_claims(reversed_home, (RMSE,))[0].verdict == "reversed"
    # Seeds that straddle each other: a difference whose interval holds 0.
    mixed = _home(tmp_path / "m", {"blip-fuseppo": [[0.1] * 2, [0.3] * 2], "vl-safe": [[0.15] * 2, [0.25] * 2]})
    (check,) = check_claims(mixed, (RMSE,))
    assert check.verdict == "not separated" and check.interval[0] < 0 < check.interval[1]


def test_a_missing_method_is_not_measured_and_says_which(tmp_path):
    home = _home(tmp_path, {"blip-fuseppo": [[0.1] * 2]})
    (check,) = check_claims(home, (RMSE,))
    assert check.verdict == "not measured" and check.missing == ("vl-safe",)
    assert "not measured (no vl-safe)" in claims_markdown([check])


def test_a_metric_that_a_methods_logs_cannot_give_is_not_measured_and_says_whose(tmp_path):
    home = _home(tmp_path, {"blip-fuseppo": [[0.1] * 2], "vl-safe": [[0.3] * 2]})  # logs without the leader
    (check,) = check_claims(
        home, (Claim("test", "a follows further", "blip-fuseppo", "vl-safe", "headway_under_1s_share"),)
    )
    assert check.verdict == "not measured"
    assert check.missing == (
        "headway_under_1s_share in blip-fuseppo's logs",
        "headway_under_1s_share in vl-safe's logs",
    )


def test_every_paper_claim_names_a_known_method_and_a_lower_is_better_metric():
    from baselines.registry import METHODS

    assert PAPER_CLAIMS  # a loop over none would check nothing
    for claim in PAPER_CLAIMS:
        # a variant is its method's name with what sets it apart: "blip-fuseppo (captioner learned)"
        methods = {name.split(" (")[0] for name in (claim.better, claim.worse)}
        assert methods <= set(METHODS) and claim.better != claim.worse
        assert claim.metric in ("rmse_m", "failure_rate", "steering_std")


def test_compare_writes_the_checks_and_the_summary_shows_them(tmp_path):
    runs = tmp_path / "runs"
    rmse_by_method = {"blip-fuseppo": 0.1, "ppo-pid": 0.2, "ppo": 0.2, "blip-fuseppo-linear": 0.05, "vl-safe": 0.3}
    for method, offset in rmse_by_method.items():
        for seed in range(2):
            fake_run(runs, f"{method}-{seed}", method=method, seed=seed, offsets=[offset] * 3)
    report = compare([runs], tmp_path / "out")
    frame = pd.read_csv(report.out / "claims_curved-traffic.csv")
    assert len(frame) == len(PAPER_CLAIMS)
    by_pair = {(r.better, r.worse, r.metric): r.verdict for r in frame.itertuples()}
    assert by_pair[("blip-fuseppo", "vl-safe", "rmse_m")] == "holds"
    assert by_pair[("vl-safe", "ddpg", "rmse_m")] == "not measured"
    assert by_pair[("blip-fuseppo", "ppo-pid", "rmse_m")] == "holds"
    assert by_pair[("ppo-pid", "ppo", "rmse_m")] == "not separated"  # equal offsets: a difference of 0
    assert by_pair[("blip-fuseppo", "blip-fuseppo-linear", "rmse_m")] == "reversed"
    rows = _markdown_rows((report.out / "claims_curved-traffic.md").read_text())
    assert rows[0][5] == "holds" and rows[0][3].startswith("+0.200 [") and rows[0][6:] == ["-", "-"]  # 2 seeds
    summary = (report.out / "summary.md").read_text()
    assert "### The paper's findings on `curved-traffic`" in summary and "](claims_curved-traffic.md)" in summary


def test_a_comparison_without_two_of_a_claims_methods_checks_none(tmp_path):
    fake_run(tmp_path / "runs", "ppo-0", method="ppo")
    report = compare([tmp_path / "runs"], tmp_path / "out")
    assert not (report.out / "claims_curved-traffic.md").exists()
    assert "findings not checked" in (report.out / "summary.md").read_text()


def test_the_cli_prints_each_checked_finding_and_its_json_holds_them(tmp_path, capsys):
    from lkbench.cli import main

    for method, offset in (("blip-fuseppo", 0.1), ("vl-safe", 0.3)):
        fake_run(tmp_path / "runs", method, method=method, offsets=[offset] * 3)
    assert main(["compare", str(tmp_path / "runs"), "--out", str(tmp_path / "out")]) == 0
    printed = capsys.readouterr().out
    assert "finding on curved-traffic: blip-fuseppo < vl-safe in rmse_m (ordering): holds, difference +0.200" in printed
    assert "ppo-pid" not in printed  # findings without their methods are not printed
    assert main(["compare", str(tmp_path / "runs"), "--out", str(tmp_path / "out"), "--json"]) == 0
    checks = json.loads(capsys.readouterr().out)["claims"]["curved-traffic"]
    assert checks[0]["verdict"] == "holds" and checks[1]["verdict"] == "not measured"
    assert checks[1]["difference"] is None  # NaN written as null: valid JSON


def test_the_captions_claims_are_checked_with_the_learned_captioner_too(tmp_path):
    runs = tmp_path / "runs"
    for seed in range(2):
        fake_run(runs, f"ppo-pid-{seed}", method="ppo-pid", seed=seed, offsets=[0.2, 0.2])
        fake_run(runs, f"blip-fuseppo-{seed}", method="blip-fuseppo", seed=seed, offsets=[0.2, 0.2])
        learned = fake_run(runs, f"learned-{seed}", method="blip-fuseppo", seed=seed, offsets=[0.1, 0.1])
        config = yaml.safe_load((learned / "config.yaml").read_text())
        config["scenario"] = {"semantic": {"captioner": "learned"}}
        (learned / "config.yaml").write_text(yaml.safe_dump(config))
    assert LEARNED_CAPTIONS == "blip-fuseppo (captioner learned)"  # the name docs/running.md gives
    frame = pd.read_csv(compare([runs], tmp_path / "out").out / "claims_curved-traffic.csv")
    verdicts = {(r.better, r.metric): r.verdict for r in frame.itertuples() if r.worse == "ppo-pid"}
    assert verdicts[("blip-fuseppo", "rmse_m")] == "not separated"  # the template captions: equal offsets
    assert verdicts[(LEARNED_CAPTIONS, "rmse_m")] == "holds"  # the learned ones: 0.1 against 0.2 m
    assert verdicts[(LEARNED_CAPTIONS, "failure_rate")] == "not separated"  # no trial failed
