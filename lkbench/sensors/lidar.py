"""A 2-D pseudo-LiDAR: rays from the ego car against road boundaries and vehicle rectangles.

Beam layout (``beams`` = B, ``fov_deg`` = F, step = F / B): beam ``i`` points at the relative angle
``((2 i + 1 - B) / 2) * step`` from the heading, positive to the car's *right* (highway-env's
heading increases clockwise on screen). Beam 0 is the leftmost, beam B - 1 the rightmost, so the
left-right mirror of a scan is exactly ``ranges[::-1]``. For the paper's 180 beams over 180 deg,
beam ``i`` sits at ``-89.5 + i`` deg: -89.5 (left) ... -0.5, +0.5 ... +89.5 (right); no beam
points straight ahead.

A scan works in the car's frame (x forward, y right). It keeps only segments near enough (one
vectorised bounding-box test), then pairs every kept segment with the few beams its angular
span covers, intersects just those pairs and takes the minimum per beam. A 1 m boundary segment
covers a handful of beams, so this does far less work than intersecting every beam with every
segment.
"""

from __future__ import annotations

import numpy as np

from lkbench.scenario import Lidar

__all__ = ["LidarScanner", "normalise", "vehicle_edges"]

_SPAN_MARGIN_RAD = 1e-6
"""Angular slack when picking a segment's candidate beams; the exact intersection test decides."""


def vehicle_edges(vehicles: np.ndarray) -> np.ndarray:
    """The four edges of each vehicle rectangle, (4 K, 4) rows ``x1, y1, x2, y2`` in world metres.

    ``vehicles`` is (K, 5) with rows ``[x, y, heading_rad, length_m, width_m]``, (x, y) the centre.
    """
    vehicles = np.asarray(vehicles, dtype=float).reshape(-1, 5)
    heading = vehicles[:, 2]
    cos, sin = np.cos(heading), np.sin(heading)
    half_length, half_width = vehicles[:, 3] / 2, vehicles[:, 4] / 2
    # Corners front-left, front-right, rear-right, rear-left as (along, across) signs: consecutive
    # corners (cyclically) are the four edges.
    along = np.array([1.0, 1.0, -1.0, -1.0])[None, :] * half_length[:, None]
    across = np.array([-1.0, 1.0, 1.0, -1.0])[None, :] * half_width[:, None]
    x = vehicles[:, :1] + along * cos[:, None] - across * sin[:, None]
    y = vehicles[:, 1:2] + along * sin[:, None] + across * cos[:, None]
    x_end, y_end = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    return np.stack([x, y, x_end, y_end], axis=2).reshape(-1, 4)


def normalise(ranges_m: np.ndarray, range_m: float) -> np.ndarray:
    """Ranges as float32 in [0, 1] (1 = nothing within ``range_m``), the observation's scale."""
    return np.clip(np.asarray(ranges_m, dtype=np.float32) / np.float32(range_m), 0.0, 1.0).astype(np.float32)


class LidarScanner:
    """Casts the scenario's LiDAR beams from a pose against line segments and vehicles.

    :param lidar: beam count, field of view (centred on the heading) and maximum range in metres.

    ``angles_rad`` holds the (B,) beam angles relative to the heading, positive to the right,
    ordered left to right.
    """

    def __init__(self, lidar: Lidar):
        self.beams = lidar.beams
        self.range_m = float(lidar.range_m)
        self.step_rad = np.radians(lidar.fov_deg) / lidar.beams
        # Integer numerators make beam i and beam B-1-i exact negatives, so mirroring is bit-exact.
        self.angles_rad = (2 * np.arange(lidar.beams) + 1 - lidar.beams) * (self.step_rad / 2)
        magnitude = np.abs(self.angles_rad)
        self._dir_x = np.cos(magnitude)
        self._dir_y = np.sign(self.angles_rad) * np.sin(magnitude)
        # Index of a relative angle a on the beam grid: i = a / step + (B - 1) / 2.
        self._index_offset = (lidar.beams - 1) / 2

    def scan(
        self,
        origin_xy: np.ndarray,
        heading: float,
        segments: np.ndarray,
        vehicles: np.ndarray | None = None,
    ) -> np.ndarray:
        """Range in metres along every beam, (B,) float32, ``range_m`` where nothing is hit.

        :param origin_xy: (2,) sensor position in world metres (the env puts it on the front bumper).
        :param heading: ego heading in radians (highway-env convention).
        :param segments: (S, 4) static line segments ``x1, y1, x2, y2`` (kerbs, guardrails).
        :param vehicles: (K, 5) other vehicles ``[x, y, heading_rad, length_m, width_m]``; leave
            the ego car out, or every beam hits it from inside.
        """
        segments = np.asarray(segments, dtype=float).reshape(-1, 4)
        if vehicles is not None and len(vehicles):
            segments = np.concatenate([segments, vehicle_edges(vehicles)])
        ranges = np.full(self.beams, self.range_m)
        local = self._in_range_local(np.asarray(origin_xy, dtype=float), float(heading), segments)
        if len(local):
            seg_index, beam_index = self._candidate_pairs(local)
            if len(seg_index):
                hit = self._intersect(local[seg_index], beam_index)
                valid = hit < self.range_m
                np.minimum.at(ranges, beam_index[valid], hit[valid])
        return ranges.astype(np.float32)

    def _in_range_local(self, origin_xy: np.ndarray, heading: float, segments: np.ndarray) -> np.ndarray:
        """Segments that may lie within range, in the car frame (x forward, y right), (S', 4).

        The cull is a bounding-box test against the square of half-side ``range_m``: cheap and
        conservative; hits farther than ``range_m`` are dropped after intersecting.
        """
        ox, oy = origin_xy
        x1, y1, x2, y2 = segments.T
        r = self.range_m
        keep = (
            (np.minimum(x1, x2) <= ox + r)
            & (np.maximum(x1, x2) >= ox - r)
            & (np.minimum(y1, y2) <= oy + r)
            & (np.maximum(y1, y2) >= oy - r)
        )
        c, s = np.cos(heading), np.sin(heading)
        # World -> car frame for both endpoints: [dx, dy] @ [[c, -s], [s, c]] = (forward, right).
        rotate = np.array([[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, c, -s], [0.0, 0.0, s, c]])
        return (segments[keep] - np.array([ox, oy, ox, oy])) @ rotate

    def _candidate_pairs(self, local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(segment, beam) index pairs whose beam angle lies within the segment's angular span."""
        a1 = np.arctan2(local[:, 1], local[:, 0])
        a2 = np.arctan2(local[:, 3], local[:, 2])
        low, high = np.minimum(a1, a2), np.maximum(a1, a2)
        # A segment subtends under 180 deg: a wider [low, high] means it passes behind the car and
        # actually covers [high, pi] and [-pi, low], i.e. beams from `high` up and from `low` down.
        wraps = high - low > np.pi
        inv_step = 1.0 / self.step_rad
        first = np.ceil((np.where(wraps, high, low) - _SPAN_MARGIN_RAD) * inv_step + self._index_offset)
        last = np.floor((np.where(wraps, np.pi, high) + _SPAN_MARGIN_RAD) * inv_step + self._index_offset)
        seg = np.arange(len(local))
        if wraps.any():
            w = np.flatnonzero(wraps)
            first = np.concatenate([first, np.zeros(len(w))])
            last = np.concatenate([last, np.floor((low[w] + _SPAN_MARGIN_RAD) * inv_step + self._index_offset)])
            seg = np.concatenate([seg, w])
        first = np.maximum(first, 0).astype(np.int64)
        last = np.minimum(last, self.beams - 1).astype(np.int64)
        counts = np.maximum(last - first + 1, 0)
        seg_index = np.repeat(seg, counts)
        # Beam index = first beam of its segment + position within that segment's run.
        run_start = np.cumsum(counts) - counts
        beam_index = np.arange(len(seg_index)) - np.repeat(run_start - first, counts)
        return seg_index, beam_index

    def _intersect(self, local: np.ndarray, beam_index: np.ndarray) -> np.ndarray:
        """Distance along each paired beam to its segment, inf where the beam misses it.

        Solves t d = p + u e for a beam direction d and segment p + u e, u in [0, 1]:
        t = (p x e) / (d x e), u = (p x d) / (d x e).
        """
        dx, dy = self._dir_x[beam_index], self._dir_y[beam_index]
        px, py = local[:, 0], local[:, 1]
        ex, ey = local[:, 2] - px, local[:, 3] - py
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / (dx * ey - dy * ex)
            t = (px * ey - py * ex) * inv
            u = (px * dy - py * dx) * inv
        hit = (t >= 0.0) & (u >= 0.0) & (u <= 1.0)
        return np.where(hit, t, np.inf)
