"""The paper's hybrid lane-keeping reward and its linear ablation, as pure functions.

The paper states its thresholds in camera pixels. It converts them with its own factor, a 5 m lane
spanning 235 px, i.e. 0.02128 m/px, and so do we: d_lane = 100 px = 2.13 m, d_clip = 80 px =
1.70 m (and the termination threshold 85 px = 1.81 m). The LiDAR thresholds are already metres.

Terms are reported unweighted under the names ``lane``, ``center``, ``speed`` and ``lidar``
(highway-env style), and ``headway`` where the scenario adds that term (``reward.headway``, not the
paper's); the weights ``w_*`` and ``lidar_scale`` come from the scenario's
:class:`~lkbench.scenario.Reward`. One vectorised core serves both the per-step env call and
whole logs.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from lkbench.scenario import Reward

__all__ = ["REWARD_TERMS", "headway_terms", "lidar_term", "lidar_terms", "compute_reward", "compute_rewards"]

REWARD_TERMS = ("lane", "center", "speed", "lidar")
"""Names of the unweighted terms, in the order they are reported."""


def lidar_terms(d_min_m: ArrayLike, cfg: Reward) -> np.ndarray:
    """The authors' piecewise LiDAR term on the scan minimum ``m`` (metres), element-wise.

    ``-b1 (d_mid - m) / (d_mid - d_low)`` for ``d_low <= m <= d_mid`` (a ramp towards a close
    obstacle), else ``-b2 + b3 m`` for ``m < d_crit`` (danger), else 0; on top of that ``+r_bonus``
    when ``m`` lies in any of the closed ``bonus_ranges_m`` (once, even if several match).
    """
    m = np.asarray(d_min_m, dtype=float)
    base = np.select(
        [(m >= cfg.d_low_m) & (m <= cfg.d_mid_m), m < cfg.d_crit_m],
        [-cfg.b1 * (cfg.d_mid_m - m) / (cfg.d_mid_m - cfg.d_low_m), -cfg.b2 + cfg.b3 * m],
        default=0.0,
    )
    in_bonus = np.zeros(m.shape, dtype=bool)
    for low, high in cfg.bonus_ranges_m:
        in_bonus |= (m >= low) & (m <= high)
    return base + cfg.r_bonus * in_bonus


def headway_terms(leader_gap_m: ArrayLike, speed_kmh: ArrayLike, min_s: float) -> np.ndarray:
    """The headway term, element-wise: ``-clip((min_s - h) / min_s, 0, 1)`` with the time headway
    ``h = gap / speed`` to the car ahead (0 where there is none: a NaN gap; -1 when touching).

    A car at a standstill behind another has an infinite headway (it cannot close in) unless touching.
    """
    gap_m = np.asarray(leader_gap_m, dtype=float)
    speed_mps = np.maximum(np.asarray(speed_kmh, dtype=float) / 3.6, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        headway_s = np.where(gap_m <= 0, 0.0, gap_m / speed_mps)
    shortfall = np.clip((min_s - headway_s) / min_s, 0.0, 1.0)
    return np.where(np.isnan(gap_m), 0.0, -shortfall)


def lidar_term(d_min_m: float, cfg: Reward) -> float:
    """:func:`lidar_terms` for one scan minimum, as a float."""
    return float(lidar_terms(d_min_m, cfg))


def compute_rewards(
    offset_m: ArrayLike,
    speed_kmh: ArrayLike,
    lidar_min_m: ArrayLike,
    failed: ArrayLike,
    cfg: Reward,
    leader_gap_m: ArrayLike = np.nan,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Rewards and their unweighted terms for arrays of steps (inputs broadcast together).

    ``offset_m`` is the signed lateral offset from the lane centre, ``speed_kmh`` the speed,
    ``lidar_min_m`` the scan minimum, ``failed`` marks early terminations, ``leader_gap_m`` the gap to
    the car ahead in the ego's lane (NaN: none; read only with ``cfg.headway``). With ``d = |offset|``:

    - hybrid (the paper): lane = 1 - d / d_lane, center = -k_center (d / d_clip)^2,
      speed = -((v - v_target) / v_target)^2;
    - linear (the reward-nonlinearity ablation, our definition): the two quadratic terms made
      linear, center = -k_center d / d_clip, speed = -|v - v_target| / v_target;
    - both: lidar = :func:`lidar_terms`, and
      ``R = clip(w_lane lane + w_speed speed + w_lidar lidar / lidar_scale + w_center center, +-r_clip)``,
      replaced by ``-r_fail`` (unclipped) on failed steps;
    - with ``cfg.headway``: ``+ headway.weight headway`` inside the clip, headway = :func:`headway_terms`.

    Returns ``(total, terms)`` where ``terms`` holds the named terms and ``total``.
    """
    distance = np.abs(np.asarray(offset_m, dtype=float))
    speed_error = (np.asarray(speed_kmh, dtype=float) - cfg.v_target_kmh) / cfg.v_target_kmh
    centre_ratio = distance / cfg.d_clip_m
    if cfg.variant == "hybrid":
        center, speed = -cfg.k_center * centre_ratio**2, -(speed_error**2)
    else:
        center, speed = -cfg.k_center * centre_ratio, -np.abs(speed_error)
    lane = 1.0 - distance / cfg.d_lane_m
    lidar = lidar_terms(lidar_min_m, cfg)
    weighted = cfg.w_lane * lane + cfg.w_speed * speed + cfg.w_lidar * lidar / cfg.lidar_scale + cfg.w_center * center
    terms = dict(zip(REWARD_TERMS, np.broadcast_arrays(lane, center, speed, lidar)))
    if cfg.headway is not None:
        headway = headway_terms(leader_gap_m, speed_kmh, cfg.headway.min_s)
        weighted = weighted + cfg.headway.weight * headway
        terms["headway"] = np.broadcast_to(headway, terms["lane"].shape)
    total = np.where(np.asarray(failed, dtype=bool), -cfg.r_fail, np.clip(weighted, -cfg.r_clip, cfg.r_clip))
    terms["total"] = total
    return total, terms


def compute_reward(
    offset_m: float,
    speed_kmh: float,
    lidar_min_m: float,
    failed: bool,
    cfg: Reward,
    leader_gap_m: float = math.nan,
) -> tuple[float, dict[str, float]]:
    """The reward of one step and its unweighted terms (for ``info["rewards"]``); see :func:`compute_rewards`."""
    total, terms = compute_rewards(offset_m, speed_kmh, lidar_min_m, failed, cfg, leader_gap_m)
    return float(total), {name: float(value) for name, value in terms.items()}
