"""A top-down picture of a scenario: road, lane markings, guardrails, traffic and ego start poses.

With ``camera.view: front`` an inset shows the front camera's frame at the reset's ego pose.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.patches import FancyArrow, Polygon  # noqa: E402
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar  # noqa: E402

from lkbench import road as roads  # noqa: E402
from lkbench.atomic import write_with  # noqa: E402
from lkbench.env import LaneKeepingEnv  # noqa: E402
from lkbench.scenario import Scenario  # noqa: E402

__all__ = ["draw_preview"]


def _scale_bar_m(span_m: float) -> float:
    """A round scale-bar length of about a fifth of the picture."""
    raw = span_m / 5
    magnitude = 10 ** math.floor(math.log10(raw))
    return min((step * magnitude for step in (1, 2, 5, 10)), key=lambda x: abs(x - raw))


def draw_preview(scenario: Scenario, out: Path, seed: int = 0) -> Path:
    """Draw ``scenario`` to the PNG ``out`` (traffic placed as at a reset with ``seed``)."""
    env = LaneKeepingEnv(scenario, render_mode="rgb_array")
    env.reset(seed=seed)
    geometry = env.geometry
    xy, heading = geometry.centerline_xy, geometry.centerline_heading
    right = np.stack([-np.sin(heading), np.cos(heading)], axis=1)
    half = geometry.road_half_width_m

    fig, ax = plt.subplots(figsize=(9, 7))
    ax.set_facecolor("#6b8f4e")
    # Quads between consecutive samples: a self-crossing road (a loop) still fills correctly.
    left_edge, right_edge = xy - half * right, xy + half * right
    for i in range(len(xy) - 1):
        quad = np.array([left_edge[i], left_edge[i + 1], right_edge[i + 1], right_edge[i]])
        ax.add_patch(Polygon(quad, closed=True, facecolor="#4a4a4f", edgecolor="#4a4a4f", linewidth=0.6))
    segments = geometry.marking_segments.reshape(-1, 2, 2)
    ax.add_collection(LineCollection(segments[geometry.marking_continuous], colors="white", linewidths=1.2))
    ax.add_collection(LineCollection(segments[~geometry.marking_continuous], colors="white", linewidths=0.9))
    boundary = geometry.boundary_segments.reshape(-1, 2, 2)
    if geometry.guardrails:
        ax.add_collection(LineCollection(list(boundary), colors="#c9ccd1", linewidths=2.5, label="guardrail"))
    else:
        ax.add_collection(LineCollection(list(boundary), colors="#9a8f7a", linewidths=1.0, label="kerb"))

    def box(x, y, h, length, width, colour, label=None):
        corners = np.array([[length, width], [length, -width], [-length, -width], [-length, width]]) / 2
        rot = np.array([[math.cos(h), -math.sin(h)], [math.sin(h), math.cos(h)]])
        ax.add_patch(
            Polygon(
                corners @ rot.T + [x, y], closed=True, facecolor=colour, edgecolor="black", linewidth=0.5, label=label
            )
        )

    for i, (x, y, heading, length, width) in enumerate(env.traffic_boxes()):
        box(x, y, heading, length, width, colour="#3c7dd9", label="IDM traffic" if i == 0 else None)
    poses = (
        roads.start_poses(scenario)
        if scenario.ego.start == "cyclic"
        else [roads.random_start(scenario, np.random.default_rng(seed + k)) for k in range(12)]
    )
    for i, pose in enumerate(poses):
        lane_index, s = roads.locate(env.network, pose.s_m, pose.lane)
        lane = env.network.get_lane(lane_index)
        px, py = lane.position(s, pose.lateral_m)
        h = lane.heading_at(s) + pose.heading_rad
        ax.add_patch(
            FancyArrow(
                px,
                py,
                3.5 * math.cos(h),
                3.5 * math.sin(h),
                width=0.35,
                head_width=1.2,
                head_length=1.2,
                color="#e02020",
                label=f"ego start ({scenario.ego.start})" if i == 0 else None,
            )
        )

    xmin, ymin, xmax, ymax = geometry.bounds(margin_m=8.0)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymax, ymin)  # highway-env's y axis points down on screen
    ax.set_aspect("equal")
    bar = _scale_bar_m(xmax - xmin)
    ax.add_artist(
        AnchoredSizeBar(
            ax.transData,
            bar,
            f"{bar:g} m",
            "lower left",
            pad=0.4,
            borderpad=0.6,
            size_vertical=0.012 * (ymax - ymin),
            frameon=True,
            fontproperties={"size": 10},
        )
    )
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    c = scenario.conditions
    ax.set_title(
        f"{scenario.name}: {scenario.road.lanes} x {scenario.road.lane_width_m:g} m lanes, "
        f"{scenario.road.length_m:.0f} m, "
        f"{scenario.traffic.vehicles} vehicles, {c.lighting}/{c.weather}, wear {c.marking_wear:g}",
        fontsize=10,
    )
    ax.legend(loc="upper right", fontsize=8, framealpha=0.9)
    if scenario.camera.view == "front":
        # What the windscreen camera sees at the reset's ego pose, as drive --video shows it.
        inset = ax.inset_axes((0.64, 0.04, 0.34, 0.34))
        frame = env.render()
        assert frame is not None  # render_mode="rgb_array"
        inset.imshow(frame)
        inset.set_xticks([])
        inset.set_yticks([])
        inset.set_xlabel("front camera at the ego start", fontsize=8)
    write_with(out, lambda tmp: fig.savefig(tmp, dpi=120, bbox_inches="tight", format="png"))
    plt.close(fig)
    env.close()
    return out
