"""The paper's findings, checked one by one on a comparison's aggregates (``lkbench compare``).

Each claim says that one method does better than another on one metric (lower is better for
every metric used here). The check is the difference ``worse - better`` of the two means over
seeds, with a 95 % interval from the two groups' own two-level bootstrap replicates (seeds, then
trials within each seed), drawn independently: training seeds of different methods are separate
runs. A claim *holds* where the whole interval is above 0, is *reversed* where it is below 0, and
the two methods are *not separated* where it holds 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import pandas as pd

from lkbench.aggregate import Aggregate
from lkbench.metrics import percentile_interval

__all__ = ["Claim", "ClaimCheck", "PAPER_CLAIMS", "check_claims", "any_measured", "claims_frame", "claims_markdown"]

Verdict = Literal["holds", "reversed", "not separated", "not measured"]


@dataclass(frozen=True)
class Claim:
    """One finding of the paper: ``better`` has a lower ``metric`` than ``worse``."""

    name: str
    """Short name of the finding, e.g. ``PID ablation``."""
    paper: str
    """What the paper says, in a few words."""
    better: str
    """The method the paper finds better."""
    worse: str
    """The method it is compared with."""
    metric: str
    """A metric key of ``lkbench.metrics.METRIC_KEYS`` where lower is better."""


PAPER_CLAIMS = (
    Claim("ordering", "BLIP-FusePPO tracks the lane better than VL-SAFE", "blip-fuseppo", "vl-safe", "rmse_m"),
    Claim("ordering", "VL-SAFE tracks the lane better than DDPG", "vl-safe", "ddpg", "rmse_m"),
    Claim("VLM ablation", "the caption tokens lower the tracking error", "blip-fuseppo", "ppo-pid", "rmse_m"),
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
    """Methods the comparison did not hold (verdict ``not measured``)."""

    @property
    def shown_difference(self) -> str:
        """The difference and its interval as the summary and the terminal show them."""
        return f"{self.difference:+.3f} [{self.interval[0]:+.3f}, {self.interval[1]:+.3f}]"


def _verdict(low: float, high: float) -> Verdict:
    if low > 0:
        return "holds"
    if high < 0:
        return "reversed"
    return "not separated"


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
        low, high = percentile_interval(worse.mean_draws[claim.metric] - better.mean_draws[claim.metric])
        checks.append(
            ClaimCheck(
                claim,
                _verdict(low, high),
                better_mean=better.mean[claim.metric],
                worse_mean=worse.mean[claim.metric],
                difference=worse.mean[claim.metric] - better.mean[claim.metric],
                interval=(low, high),
                seeds=(len(better.group.evaluations), len(worse.group.evaluations)),
            )
        )
    return checks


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
            }
            for c in checks
        ]
    )


def claims_markdown(checks: list[ClaimCheck]) -> str:
    """The checks as a Markdown table, one row per claim."""
    lines = [
        "| claim | the paper says | measured here | difference [95 % interval] | seeds | verdict |",
        "|---|---|---|---|---|---|",
    ]
    for c in checks:
        claim = c.claim
        if c.verdict == "not measured":
            lines.append(f"| {claim.name} | {claim.paper} | - | - | - | not measured (no {', '.join(c.missing)}) |")
            continue
        measured = f"{claim.metric}: {claim.better} {c.better_mean:.3f}, {claim.worse} {c.worse_mean:.3f}"
        lines.append(
            f"| {claim.name} | {claim.paper} | {measured} | {c.shown_difference} | {c.seeds[0]} / {c.seeds[1]} "
            f"| {c.verdict} |"
        )
    return "\n".join(lines) + "\n"
