"""A top-down picture of a scenario: road, lane markings, guardrails, traffic and ego start poses.

With ``camera.view: front`` an inset shows the front camera's frame at the reset's ego pose.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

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


Place = Literal[
    "lower left",
    "lower right",
    "upper left",
    "upper right",
    "center left",
    "center right",
    "lower center",
    "upper center",
]
PLACES: dict[Place, tuple[float, float]] = {
    "lower left": (0.0, 0.0),
    "lower right": (1.0, 0.0),
    "upper left": (0.0, 1.0),
    "upper right": (1.0, 1.0),
    "center left": (0.0, 0.5),
    "center right": (1.0, 0.5),
    "lower center": (0.5, 0.0),
    "upper center": (0.5, 1.0),
}
"""Where the picture's overlays may sit (matplotlib's names), in order of preference, with where along each
axis the overlay's box lies (0: at the low end, 0.5: centred, 1: at the high end)."""


def _covered(road_xy: np.ndarray, along: tuple[float, float], size: tuple[float, float]) -> int:
    """How many of ``road_xy`` (axes fractions) a box of ``size`` at place ``along`` covers, with a margin."""
    (width, height), margin = size, 0.02
    x0, y0 = along[0] * (1 - width), along[1] * (1 - height)
    inside = (road_xy[:, 0] >= x0 - margin) & (road_xy[:, 0] <= x0 + width + margin)
    inside &= (road_xy[:, 1] >= y0 - margin) & (road_xy[:, 1] <= y0 + height + margin)
    return int(inside.sum())


def _emptiest_places(road_xy: np.ndarray, sizes: list[tuple[float, float]]) -> list[Place]:
    """A place for each overlay of ``sizes`` (width, height in axes fractions), largest first, each the free
    place whose box covers the fewest of the road's points ``road_xy`` (in axes fractions)."""
    free, chosen = dict(PLACES), dict[int, Place]()
    for index in sorted(range(len(sizes)), key=lambda i: -sizes[i][0] * sizes[i][1]):
        # min keeps the first of equals: the preferred place
        name = min(free, key=lambda place: _covered(road_xy, free[place], sizes[index]))
        chosen[index] = name
        del free[name]
    return [chosen[i] for i in range(len(sizes))]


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
    arrows_xy = []
    for i, pose in enumerate(poses):
        lane_index, s = roads.locate(env.network, pose.s_m, pose.lane)
        lane = env.network.get_lane(lane_index)
        px, py = lane.position(s, pose.lateral_m)
        h = lane.heading_at(s) + pose.heading_rad
        arrows_xy.append((px, py))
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
    # The scale bar, the legend and the camera inset each go to the place where they hide least of the
    # road and the ego's start arrows (all in axes fractions; the y axis is drawn downwards).
    drawn_xy = np.concatenate([left_edge, xy, right_edge, np.reshape(arrows_xy, (-1, 2))])
    road_fraction = np.column_stack([(drawn_xy[:, 0] - xmin) / (xmax - xmin), (ymax - drawn_xy[:, 1]) / (ymax - ymin)])
    legend_rows = len(ax.get_legend_handles_labels()[1])
    front = scenario.camera.view == "front"
    sizes = [(bar / (xmax - xmin) + 0.06, 0.11), (0.3, 0.03 + 0.05 * legend_rows)] + [(0.36, 0.40)] * front
    bar_place, legend_place, *inset_place = _emptiest_places(road_fraction, sizes)
    ax.add_artist(
        AnchoredSizeBar(
            ax.transData,
            bar,
            f"{bar:g} m",
            bar_place,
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
    ax.legend(loc=legend_place, fontsize=8, framealpha=0.9)
    if front:
        # What the windscreen camera sees at the reset's ego pose, as drive --video shows it.
        along_x, along_y = PLACES[inset_place[0]]  # the box of 0.36 x 0.40 holds the frame and its label
        inset = ax.inset_axes((0.01 + 0.64 * along_x, 0.05 + 0.60 * along_y, 0.34, 0.34))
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
