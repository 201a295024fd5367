"""MP4 of the camera with the lateral offset, speed and steering written on each frame; two drives side by side.

The text sits on a darkened box and is drawn once per frame in white: a dark outline drawn under it (a
thicker pass of the same text) advances each glyph further than the thin one does, so the two passes drift
apart along the line and every glyph looks doubled.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import cv2
import imageio.v2 as imageio
import numpy as np

__all__ = ["EpisodeRecorder", "FirstEpisode", "Mp4Writer", "SideBySide", "draw_text_box", "label_bar"]

_FONT = cv2.FONT_HERSHEY_SIMPLEX
_WHITE = (255, 255, 255)
_DIVIDER_PX = 4
"""The dark strip between the two panels of a side-by-side video (even: 4:2:0 H.264 needs even widths)."""
_BOX_SHADE = 0.3
"""What remains of the picture under the text box: dark enough for white text, the road still seen through."""


def _font_scale(height_px: int) -> float:
    """Text about 1/25 of the frame's height, never smaller than readable on a 96 px camera's 384 px video."""
    return max(height_px / 400, 0.35) * 0.7


def draw_text_box(frame: np.ndarray, lines: Sequence[str], font_scale: float) -> None:
    """Write ``lines`` in white on a darkened box in ``frame``'s top-left corner, in place.

    :param frame: an RGB ``uint8`` image (H, W, 3), C-contiguous.
    :param lines: the lines of text, top to bottom.
    :param font_scale: OpenCV's font scale (1.0: glyphs about 22 px tall).
    """
    sizes = [cv2.getTextSize(text, _FONT, font_scale, 1) for text in lines]
    pad_px = max(int(6 * font_scale), 3)
    # One ascent and descent for every line (OpenCV measures each line's own descenders): even spacing.
    descent_px = max(baseline for _, baseline in sizes)
    line_px = max(height for (_, height), _ in sizes) + descent_px + pad_px // 2
    width_px = min(max(width for (width, _), _ in sizes) + 2 * pad_px, frame.shape[1])
    height_px = min(line_px * len(lines) + pad_px, frame.shape[0])
    box = frame[:height_px, :width_px]
    box[:] = (box * _BOX_SHADE).astype(np.uint8)
    for i, text in enumerate(lines):
        y = pad_px // 2 + (i + 1) * line_px - descent_px
        cv2.putText(frame, text, (pad_px, y), _FONT, font_scale, _WHITE, 1, cv2.LINE_AA)


def label_bar(width_px: int, text: str, font_scale: float) -> np.ndarray:
    """A dark strip ``width_px`` wide with ``text`` in white, smaller where it would not fit: the title above a
    panel of a side-by-side video."""
    pad_px = max(int(6 * font_scale), 3)
    # The height from the nominal size and a tall line, so that every panel's bar is as high as the others.
    (_, height), baseline = cv2.getTextSize("Ag", _FONT, font_scale, 1)
    bar_px = (height + baseline + 2 * pad_px + 1) // 2 * 2  # even: H.264 in 4:2:0 needs even frame sizes
    (text_px, _), _ = cv2.getTextSize(text, _FONT, font_scale, 1)
    shrunk = font_scale * min(1.0, (width_px - 2 * pad_px) / text_px)
    bar = np.full((bar_px, width_px, 3), 32, np.uint8)
    cv2.putText(bar, text, (pad_px, pad_px + height), _FONT, shrunk, _WHITE, 1, cv2.LINE_AA)
    return bar


def _overlay_lines(info: dict) -> list[str]:
    lines = [
        f"t {info.get('time_s', 0.0):5.1f} s",
        f"offset {info['offset_m']:+.2f} m (est {info['estimated_offset_m']:+.2f})",
        f"speed {info['speed_kmh']:4.1f} km/h",
        f"steer {info.get('steering_rad', 0.0):+.3f} rad",
    ]
    if info.get("end_reason"):
        lines.append(f"end: {info['end_reason']}")
    return lines


class Mp4Writer:
    """An H.264 MP4 written frame by frame under a temporary name and renamed on :meth:`close`, so that a
    half-written video never looks finished.

    :param path: the MP4 file.
    :param fps: frames per second.
    :param crf: x264's constant rate factor (higher: smaller and blurrier; None: imageio's default).
    """

    def __init__(self, path: Path, fps: int, crf: int | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._partial = self.path.with_name(self.path.stem + ".partial" + self.path.suffix)
        # yuv420p and the index at the front: what browsers play, from the first byte read
        params = ["-pix_fmt", "yuv420p", "-movflags", "+faststart"] + (["-crf", str(crf)] if crf is not None else [])
        self._writer = imageio.get_writer(
            self._partial, fps=fps, codec="libx264", macro_block_size=1, ffmpeg_log_level="error", output_params=params
        )
        self.frames = 0

    def __enter__(self) -> Mp4Writer:
        return self

    def __exit__(self, kind: type[BaseException] | None, *_: object) -> None:
        """Move the file into place, or remove it where the block failed: half a drive is no video."""
        if kind is None:
            self.close()
            return
        self._writer.close()
        self._partial.unlink(missing_ok=True)

    def append(self, frame: np.ndarray) -> None:
        self._writer.append_data(frame)
        self.frames += 1

    def close(self) -> None:
        """Finish the file and move it into place (a second call does nothing)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None  # type: ignore[assignment]
            os.replace(self._partial, self.path)


class FirstEpisode:
    """The annotated camera of a rollout's first episode, each frame handed to ``take``: pass :meth:`on_step`
    as ``run_episodes(on_step=...)``. Frames come from ``env.render()`` (``render_mode='rgb_array'``).

    :param take: called with each annotated frame, in order.
    """

    def __init__(self, take: Callable[[np.ndarray], None]):
        self._take = take
        self._resets = 0

    def on_step(self, env, info: dict) -> None:
        """Annotate the current frame and hand it on, while the first episode lasts."""
        if info.get("time_s", 0.0) == 0.0:
            self._resets += 1
        if self._resets > 1:
            return
        frame = np.ascontiguousarray(env.render())
        draw_text_box(frame, _overlay_lines(info), _font_scale(frame.shape[0]))
        self._take(frame)


class EpisodeRecorder(FirstEpisode):
    """Records the first episode of a rollout into the MP4 ``path`` (see :class:`FirstEpisode`, :class:`Mp4Writer`)."""

    def __init__(self, path: Path, fps: int):
        self._file = Mp4Writer(path, fps)
        super().__init__(self._file.append)

    @property
    def path(self) -> Path:
        return self._file.path

    @property
    def frames(self) -> int:
        return self._file.frames

    def close(self) -> None:
        """Finish the file and move it into place."""
        self._file.close()


class SideBySide:
    """Frames of one drive written beside those of another (the right panel, given whole), each under its
    label: frame ``i`` of the left beside frame ``i`` of the right. The shorter drive holds its last frame
    (its end reason on it) until the longer one ends. The right panel is scaled to the left's height.

    :param writer: where the composed frames go (closed by its owner, after :meth:`finish`).
    :param right: the other drive's frames, annotated.
    :param labels: the titles above the left and the right panel.
    """

    def __init__(self, writer: Mp4Writer, right: Sequence[np.ndarray], labels: tuple[str, str]):
        if not right:
            raise ValueError("right: no frames (allowed: a drive's frames, at least one)")
        self._writer, self._right, self._labels = writer, right, labels
        self._bars: tuple[np.ndarray, np.ndarray] | None = None
        self._last: np.ndarray | None = None

    def _scaled(self, frame: np.ndarray, height_px: int) -> np.ndarray:
        if frame.shape[0] == height_px:
            return frame
        width_px = round(frame.shape[1] * height_px / frame.shape[0]) // 2 * 2
        return cv2.resize(frame, (width_px, height_px), interpolation=cv2.INTER_AREA)

    def _compose(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        right = self._scaled(right, left.shape[0])
        if self._bars is None:
            scale = _font_scale(left.shape[0])
            self._bars = (
                label_bar(left.shape[1], self._labels[0], scale),
                label_bar(right.shape[1], self._labels[1], scale),
            )
        left, right = np.vstack([self._bars[0], left]), np.vstack([self._bars[1], right])
        return np.hstack([left, np.full((left.shape[0], _DIVIDER_PX, 3), 32, np.uint8), right])

    def append(self, left: np.ndarray) -> None:
        """Write ``left`` beside the right drive's frame of the same index (or its last)."""
        index = min(self._writer.frames, len(self._right) - 1)
        self._writer.append(self._compose(left, self._right[index]))
        self._last = left

    def finish(self) -> None:
        """Write the rest of the right drive beside the left one's last frame (the writer stays open)."""
        if self._last is None:
            raise ValueError("the left drive gave no frame (allowed: a drive of at least its reset)")
        for index in range(self._writer.frames, len(self._right)):
            self._writer.append(self._compose(self._last, self._right[index]))
