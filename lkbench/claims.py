"""The paper's findings, checked one by one on a comparison's aggregates (``lkbench compare``).

Each claim says that one method does better than another on one metric (lower is better for
every metric used here). The check is the difference ``worse - better`` of the two means over
seeds, with a 95 % interval from the two groups' own two-level bootstrap replicates (seeds, then
trials within each seed), drawn independently: training seeds of different methods are separate
runs. A claim *holds* where the whole interval is above 0, is *reversed* where it is below 0, and
the two methods are *not separated* where it holds 0.

Where both methods have enough seeds for an IQM (rliable's interquartile mean over seeds), the same
check runs on the difference of the two IQMs, from their IQM replicates: a check that one outlying
seed does not carry the verdict.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import pandas as pd

from lkbench.aggregate import Aggregate, shown_method, unpaired_difference
from lkbench.metrics import percentile_interval, side_of_zero

__all__ = [
    "Claim",
    "ClaimCheck",
    "LEARNED_CAPTIONS",
    "PAPER_CLAIMS",
    "check_claims",
    "any_measured",
    "claims_frame",
    "checks_from_frame",
    "claims_markdown",
]

Verdict = Literal["holds", "reversed", "not separated", "not measured"]


@dataclass(frozen=True)
class Claim:
    """One finding of the paper: ``better`` has a lower ``metric`` than ``worse``."""

    name: str
    """Short name of the finding, e.g. ``PID ablation``."""
    paper: str
    """What the paper says, in a few words."""
    better: str
    """The method the paper finds better, as ``compare`` shows it (a method, or a variant such as
    ``blip-fuseppo (captioner learned)``)."""
    worse: str
    """The method it is compared with."""
    metric: str
    """A metric key of ``lkbench.metrics.METRIC_KEYS`` where lower is better."""


LEARNED_CAPTIONS = shown_method("blip-fuseppo", {"scenario": {"semantic": {"captioner": "learned"}}})
"""BLIP-FusePPO with ``semantic.captioner: learned``, as ``compare`` names its runs: ``blip-fuseppo (captioner
learned)``."""

PAPER_CLAIMS = (
    Claim("ordering", "BLIP-FusePPO tracks the lane better than VL-SAFE", "blip-fuseppo", "vl-safe", "rmse_m"),
    Claim("ordering", "VL-SAFE tracks the lane better than DDPG", "vl-safe", "ddpg", "rmse_m"),
    Claim("VLM ablation", "the caption tokens lower the tracking error", "blip-fuseppo", "ppo-pid", "rmse_m"),
    # "accurate and stable LK even under noisy or adversarial conditions" (the paper): fewer failed trials
    Claim(
        "VLM ablation",
        "the caption tokens make lane keeping more stable (fewer failed trials)",
        "blip-fuseppo",
        "ppo-pid",
        "failure_rate",
    ),
    # The same two with the captions read from the camera image: the template captioner reads the simulator's
    # truth about the weather and the light, which no camera-only agent could know.
    Claim(
        "VLM ablation, learned captions",
        "the caption tokens lower the tracking error",
        LEARNED_CAPTIONS,
        "ppo-pid",
        "rmse_m",
    ),
    Claim(
        "VLM ablation, learned captions",
        "the caption tokens make lane keeping more stable (fewer failed trials)",
        LEARNED_CAPTIONS,
        "ppo-pid",
        "failure_rate",
    ),
    Claim("PID ablation", "the PID feature lowers the tracking error", "ppo-pid", "ppo", "rmse_m"),
    # "abrupt policy failures" (the paper): every trial that ends in a failure, not only by departing
    Claim("PID ablation", "the PID feature prevents collapsed behaviour", "ppo-pid", "ppo", "failure_rate"),
    Claim(
        "reward ablation",
        "the non-linear reward gives lower lateral deviation than the linear one",
        "blip-fuseppo",
        "blip-fuseppo-linear",
        "rmse_m",
    ),
    Claim(
        "steering",
        "PID and VLM features tighten the steering distribution",
        "blip-fuseppo",
        "ppo",
        "steering_std",
    ),
)
"""The findings of the paper's results section that one evaluation table can check."""


@dataclass(frozen=True)
class ClaimCheck:
    """A claim and what the measurements say about it."""

    claim: Claim
    verdict: Verdict
    better_mean: float = float("nan")
    worse_mean: float = float("nan")
    difference: float = float("nan")
    """``worse_mean - better_mean``: positive where the paper's direction is measured."""
    interval: tuple[float, float] = (float("nan"), float("nan"))
    seeds: tuple[int, int] = (0, 0)
    """Training seeds of (better, worse)."""
    missing: tuple[str, ...] = ()
    """What the comparison did not hold (verdict ``not measured``): a method, or the metric in a method's logs."""
    better_iqm: float = float("nan")
    worse_iqm: float = float("nan")
    iqm_difference: float = float("nan")
    """``worse_iqm - better_iqm``."""
    iqm_interval: tuple[float, float] = (float("nan"), float("nan"))
    iqm_verdict: Verdict | None = None
    """The verdict on the IQM difference; None where a method has fewer than IQM_MIN_SEEDS seeds."""

    @property
    def shown_difference(self) -> str:
        """The difference and its interval as the summary and the terminal show them."""
        return _shown(self.difference, self.interval)

    @property
    def shown_means(self) -> str:
        """The metric and the two methods' means, as the summary shows them."""
        claim = self.claim
        return f"{claim.metric}: {claim.better} {self.better_mean:.3f}, {claim.worse} {self.worse_mean:.3f}"

    @property
    def shown_iqm_difference(self) -> str:
        """The IQM difference and its interval, or ``-`` where it was not computed."""
        return "-" if self.iqm_verdict is None else _shown(self.iqm_difference, self.iqm_interval)


def _shown(difference: float, interval: tuple[float, float]) -> str:
    return f"{difference:+.3f} [{interval[0]:+.3f}, {interval[1]:+.3f}]"


_VERDICTS: dict[int, Verdict] = {1: "holds", -1: "reversed", 0: "not separated"}  # by side_of_zero


def _verdict(low: float, high: float) -> Verdict:
    return _VERDICTS[side_of_zero(low, high)]


def check_claims(home: list[Aggregate], claims: tuple[Claim, ...] = PAPER_CLAIMS) -> list[ClaimCheck]:
    """Check each claim on the aggregates of the methods evaluated on the scenario they were trained on.

    :param home: one aggregate per method, all trained and evaluated on one scenario.
    :param claims: the claims to check.
    :return: one check per claim, in the claims' order.
    """
    by_method = {a.group.method: a for a in home}
    checks = []
    for claim in claims:
        missing = tuple(m for m in (claim.better, claim.worse) if m not in by_method)
        if missing:
            checks.append(ClaimCheck(claim, "not measured", missing=missing))
            continue
        better, worse = by_method[claim.better], by_method[claim.worse]
        unmeasured = tuple(
            f"{claim.metric} in {a.group.method}'s logs" for a in (better, worse) if claim.metric not in a.mean
        )
        if unmeasured:  # logs written before the metric's columns were logged
            checks.append(ClaimCheck(claim, "not measured", missing=unmeasured))
            continue
        difference, low, high = unpaired_difference(worse, better, claim.metric)
        check = ClaimCheck(
            claim,
            _verdict(low, high),
            better_mean=better.mean[claim.metric],
            worse_mean=worse.mean[claim.metric],
            difference=difference,
            interval=(low, high),
            seeds=(len(better.group.evaluations), len(worse.group.evaluations)),
        )
        checks.append(_with_iqm(check, better, worse) if better.iqm and worse.iqm else check)
    return checks


def _with_iqm(check: ClaimCheck, better: Aggregate, worse: Aggregate) -> ClaimCheck:
    """``check`` with the same test on the two methods' IQMs (both have IQM_MIN_SEEDS seeds or more)."""
    assert better.iqm is not None and worse.iqm is not None
    metric = check.claim.metric
    low, high = percentile_interval(worse.iqm_draws[metric] - better.iqm_draws[metric])
    return replace(
        check,
        better_iqm=better.iqm[metric],
        worse_iqm=worse.iqm[metric],
        iqm_difference=worse.iqm[metric] - better.iqm[metric],
        iqm_interval=(low, high),
        iqm_verdict=_verdict(low, high),
    )


def any_measured(checks: list[ClaimCheck]) -> bool:
    """Whether the comparison held both methods of at least one claim."""
    return any(c.verdict != "not measured" for c in checks)


def claims_frame(checks: list[ClaimCheck]) -> pd.DataFrame:
    """One row per check: the claim's fields, the verdict, the means, the difference and its interval."""
    return pd.DataFrame(
        [
            {
                "claim": c.claim.name,
                "paper": c.claim.paper,
                "better": c.claim.better,
                "worse": c.claim.worse,
                "metric": c.claim.metric,
                "verdict": c.verdict,
                "better_mean": c.better_mean,
                "worse_mean": c.worse_mean,
                "difference": c.difference,
                "difference_low": c.interval[0],
                "difference_high": c.interval[1],
                "better_seeds": c.seeds[0],
                "worse_seeds": c.seeds[1],
                "better_iqm": c.better_iqm,
                "worse_iqm": c.worse_iqm,
                "iqm_difference": c.iqm_difference,
                "iqm_difference_low": c.iqm_interval[0],
                "iqm_difference_high": c.iqm_interval[1],
                "iqm_verdict": c.iqm_verdict,
            }
            for c in checks
        ]
    )


def checks_from_frame(frame: pd.DataFrame) -> list[ClaimCheck]:
    """The checks of a :func:`claims_frame` read back (``claims_S.csv``); what a ``not measured`` check
    missed is not in the frame."""

    def number(value: object) -> float:
        return float("nan") if pd.isna(value) else float(value)  # type: ignore[arg-type]

    return [
        ClaimCheck(
            Claim(str(row.claim), str(row.paper), str(row.better), str(row.worse), str(row.metric)),
            row.verdict,
            better_mean=number(row.better_mean),
            worse_mean=number(row.worse_mean),
            difference=number(row.difference),
            interval=(number(row.difference_low), number(row.difference_high)),
            seeds=(int(row.better_seeds), int(row.worse_seeds)),
            better_iqm=number(row.better_iqm),
            worse_iqm=number(row.worse_iqm),
            iqm_difference=number(row.iqm_difference),
            iqm_interval=(number(row.iqm_difference_low), number(row.iqm_difference_high)),
            iqm_verdict=None if pd.isna(row.iqm_verdict) else row.iqm_verdict,
        )
        for row in frame.itertuples(index=False)
    ]


def claims_markdown(checks: list[ClaimCheck]) -> str:
    """The checks as a Markdown table, one row per claim; the IQM columns ``-`` below IQM_MIN_SEEDS seeds."""
    lines = [
        "| claim | the paper says | measured here | difference [95 % interval] | seeds | verdict "
        "| IQM difference [95 % interval] | IQM verdict |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in checks:
        claim = c.claim
        if c.verdict == "not measured":
            lines.append(
                f"| {claim.name} | {claim.paper} | - | - | - | not measured (no {', '.join(c.missing)}) | - | - |"
            )
            continue
        lines.append(
            f"| {claim.name} | {claim.paper} | {c.shown_means} | {c.shown_difference} | {c.seeds[0]} / {c.seeds[1]} "
            f"| {c.verdict} | {c.shown_iqm_difference} | {c.iqm_verdict or '-'} |"
        )
    return "\n".join(lines) + "\n"
