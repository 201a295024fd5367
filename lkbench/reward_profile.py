"""The reward against lateral offset: where a scenario's reward peaks in each lane.

The profile is measured, not derived: for every lane and every offset the real environment's car
stands at that pose on a straight stretch of the scenario's own cross-section (its lanes, widths,
shoulders, kerbs or guardrails, sensors and reward), without traffic and at the reward's target
speed, and its LiDAR scan decides the LiDAR term. A reward whose maximum is not the lane centre teaches learners to
drive off it. So does one that peaks on the centre beside a cliff: the 1 m shoulder of 4 m lanes once
put the kerb 3.0 m away, the very edge of the paper's [3, 4] m bonus band, so 1 cm towards the kerb
lost 0.15 a step and a car wandering +-0.1 m did best 0.15 m inwards, where the learners drove.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt
import numpy as np

from lkbench import road as roads
from lkbench.atomic import write_with
from lkbench.env import LaneKeepingEnv
from lkbench.reward import REWARD_TERMS, compute_rewards
from lkbench.road import StartPose
from lkbench.scenario import Scenario, scenario_from_dict

__all__ = [
    "LaneProfile",
    "CENTRED_WITHIN_M",
    "WANDER_STD_M",
    "reward_profile",
    "off_centre_warnings",
    "profile_summary",
    "draw_reward_profile",
]

CENTRED_WITHIN_M = 0.05
"""A lane's reward counts as peaking on its centre when its best offset is at most this far off."""
WANDER_STD_M = 0.1
"""Lateral spread of a car that keeps its lane but not perfectly (a stochastic policy, a slight
oscillation): the robust optimum is that of the reward averaged over this spread. A peak on the
centre beside a cliff (the old 3.0 m kerb) passes the plain test and fails this one."""
STRAIGHT_LENGTH_M = 100.0
"""Length of the straight stretch the profile is taken on; the ego sits in its middle."""


@dataclass(frozen=True)
class LaneProfile:
    """The reward of one lane against the signed lateral offset (metres, + = right of travel).

    ``weighted`` holds each term as it enters the sum (weight times term, the LiDAR one also divided
    by ``lidar_scale``) and ``total`` the clipped reward, all (N,) over ``offsets_m``.
    """

    lane: int
    offsets_m: np.ndarray
    lidar_min_m: np.ndarray
    weighted: dict[str, np.ndarray]
    total: np.ndarray

    @property
    def best_offset_m(self) -> float:
        """The offset of the highest reward (the one nearest the centre among equals)."""
        best = np.flatnonzero(self.total >= self.total.max() - 1e-12)
        return float(self.offsets_m[best[np.argmin(np.abs(self.offsets_m[best]))]])

    def wandering_total(self, std_m: float = WANDER_STD_M) -> np.ndarray:
        """The reward averaged over a normal lateral spread of ``std_m`` about each offset (ends held)."""
        step_m = float(self.offsets_m[1] - self.offsets_m[0])
        half = max(1, int(round(4 * std_m / step_m)))
        kernel = np.exp(-0.5 * (np.arange(-half, half + 1) * step_m / std_m) ** 2)
        padded = np.pad(self.total, half, mode="edge")
        return np.convolve(padded, kernel / kernel.sum(), mode="valid")

    @property
    def robust_best_offset_m(self) -> float:
        """The offset of the highest :meth:`wandering_total`: where a car that wanders a little does best."""
        return float(self.offsets_m[np.argmax(self.wandering_total())])

    @property
    def centre_lidar_min_m(self) -> float:
        """The LiDAR minimum of a car on the lane centre."""
        return float(self.lidar_min_m[np.argmin(np.abs(self.offsets_m))])


def _straight_cross_section(scenario: Scenario) -> Scenario:
    data = scenario.model_dump(mode="json")
    data["road"]["segments"] = [{"straight": {"length_m": STRAIGHT_LENGTH_M}}]
    data["traffic"]["vehicles"] = 0
    data["ego"]["speed_kmh"] = scenario.reward.v_target_kmh
    data["ego"]["lane"] = None
    data.pop("extends", None)
    data.pop("family", None)  # a family's profile is that of its own road settings
    return scenario_from_dict(data, f"{scenario.name} (straight cross-section)")


def reward_profile(scenario: Scenario, step_m: float = 0.01) -> list[LaneProfile]:
    """The reward of every lane of ``scenario`` against the offset, over +-``termination.d_reset_m``.

    :param scenario: any valid scenario; only its cross-section, sensors and reward matter.
    :param step_m: spacing of the offsets (metres).
    """
    straight = _straight_cross_section(scenario)
    cfg = straight.reward
    reach_m = straight.termination.d_reset_m
    offsets = np.round(np.arange(-reach_m, reach_m + step_m / 2, step_m) / step_m) * step_m
    env = LaneKeepingEnv(straight, sensors=[])
    profiles = []
    for lane in range(straight.road.lanes):
        # Reset on the lane centre, then slide the car across it: each offset is scanned by the env's
        # own LiDAR from its own bumper, without re-rendering the camera at every offset.
        env.reset(seed=0, options={"start": StartPose(lane, STRAIGHT_LENGTH_M / 2)})
        lane_index, local_s = roads.locate(env.network, STRAIGHT_LENGTH_M / 2, lane)
        lane_piece = env.network.get_lane(lane_index)
        heading = float(env.vehicle.heading)
        lidar_min = np.empty(len(offsets))
        for i, offset in enumerate(offsets):
            env.vehicle.position = lane_piece.position(local_s, float(offset))
            scan = env.rig.lidar.scan(env.lidar_origin(), heading, env.geometry.boundary_segments, env.traffic_boxes())
            lidar_min[i] = scan.min()
        total, terms = compute_rewards(offsets, cfg.v_target_kmh, lidar_min, False, cfg)
        weights = {
            "lane": cfg.w_lane,
            "center": cfg.w_center,
            "speed": cfg.w_speed,
            "lidar": cfg.w_lidar / cfg.lidar_scale,
        }
        weighted = {name: weights[name] * terms[name] for name in REWARD_TERMS}
        profiles.append(LaneProfile(lane, offsets, lidar_min, weighted, total))
    env.close()
    return profiles


def off_centre_warnings(scenario: Scenario, source: str) -> list[str]:
    """One line per lane whose reward, plain or averaged over :data:`WANDER_STD_M`, peaks more than
    :data:`CENTRED_WITHIN_M` off its centre."""
    lines = []
    for profile in reward_profile(scenario):
        worst = max((profile.best_offset_m, profile.robust_best_offset_m), key=abs)
        wandering = f" for a car wandering +-{WANDER_STD_M:g} m" if worst != profile.best_offset_m else ""
        if abs(worst) > CENTRED_WITHIN_M:
            lines.append(
                f"{source}: warning: reward: lane {profile.lane}'s reward peaks {worst:+.2f} m from its centre"
                f"{wandering} (a centred "
                f"car's LiDAR minimum is {profile.centre_lidar_min_m:.2f} m; the bonus band "
                f"is {', '.join(f'[{lo:g}, {hi:g}]' for lo, hi in scenario.reward.bonus_ranges_m)} m): learners "
                f"will drive off-centre; see `lkbench scenario reward-profile`"
            )
    return lines


def profile_summary(profiles: list[LaneProfile]) -> dict:
    """The ``--json`` object: per lane its best offsets, the centre's reward and LiDAR minimum."""
    lanes = {}
    for p in profiles:
        centre = int(np.argmin(np.abs(p.offsets_m)))
        lanes[str(p.lane)] = {
            "best_offset_m": p.best_offset_m,
            "robust_best_offset_m": p.robust_best_offset_m,
            "best_reward": float(p.total.max()),
            "centre_reward": float(p.total[centre]),
            "centre_lidar_min_m": p.centre_lidar_min_m,
        }
    return {"lanes": lanes, "wander_std_m": WANDER_STD_M, "centred_within_m": CENTRED_WITHIN_M}


_TERM_COLOURS = {"lane": "#1f77b4", "center": "#2ca02c", "speed": "#9467bd", "lidar": "#ff7f0e"}


def draw_reward_profile(scenario: Scenario, profiles: list[LaneProfile], out: Path) -> Path:
    """One panel per lane: the reward, its weighted terms, the wandering average and the LiDAR minimum."""
    fig, axes = plt.subplots(1, len(profiles), figsize=(5.2 * len(profiles), 4.2), squeeze=False, sharey=True)
    for ax, p in zip(axes[0], profiles):
        for name, values in p.weighted.items():
            ax.plot(p.offsets_m, values, color=_TERM_COLOURS[name], linewidth=1.0, label=f"{name} (weighted)")
        ax.plot(p.offsets_m, p.total, color="black", linewidth=2.0, label="reward R")
        ax.plot(
            p.offsets_m,
            p.wandering_total(),
            color="black",
            linestyle="--",
            linewidth=1.0,
            label=f"R for a car wandering +-{WANDER_STD_M:g} m",
        )
        ax.axvline(0.0, color="grey", linewidth=0.8)
        ax.axvline(p.best_offset_m, color="red", linewidth=1.0, label=f"best {p.best_offset_m:+.2f} m")
        ax.axvline(
            p.robust_best_offset_m,
            color="red",
            linestyle="--",
            linewidth=1.0,
            label=f"best wandering {p.robust_best_offset_m:+.2f} m",
        )
        ax.set_xlabel("lateral offset from the lane centre [m] (+ = right)")
        ax.set_title(f"lane {p.lane}: LiDAR minimum {p.centre_lidar_min_m:.2f} m on the centre", fontsize=10)
        ax.grid(alpha=0.3)
        lidar_ax = ax.twinx()
        lidar_ax.plot(p.offsets_m, p.lidar_min_m, color="grey", linewidth=0.8, linestyle=":")
        lidar_ax.set_ylabel("LiDAR minimum [m] (dotted)", color="grey", fontsize=8)
        lidar_ax.tick_params(labelsize=7, colors="grey")
    axes[0][0].set_ylabel("reward per step")
    axes[0][0].legend(fontsize=7, loc="lower left")
    road = scenario.road
    fig.suptitle(
        f"{scenario.name}: reward against offset on a straight stretch of its cross-section "
        f"({road.lanes} x {road.lane_width_m:g} m lanes, {road.shoulder_m:g} m shoulders, "
        f"{scenario.reward.v_target_kmh:g} km/h, no traffic)",
        fontsize=10,
    )
    fig.tight_layout()
    write_with(Path(out), lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return Path(out)
