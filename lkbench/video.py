"""MP4 of the camera with the lateral offset, speed and steering written on each frame."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import imageio.v2 as imageio
import numpy as np

__all__ = ["EpisodeRecorder"]


class EpisodeRecorder:
    """Records the first episode of a rollout: pass :meth:`on_step` as ``run_episodes(on_step=...)``.

    Frames come from ``env.render()`` (``render_mode='rgb_array'``); the file is written to a
    temporary name and renamed on :meth:`close`, so a half-written video never looks finished.
    """

    def __init__(self, path: Path, fps: int):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._partial = self.path.with_name(self.path.stem + ".partial" + self.path.suffix)
        self._writer = imageio.get_writer(
            self._partial, fps=fps, codec="libx264", macro_block_size=1, ffmpeg_log_level="error"
        )
        self.frames = 0
        self._resets = 0

    def on_step(self, env, info: dict) -> None:
        """Append the current frame, annotated, while the first episode lasts."""
        if info.get("time_s", 0.0) == 0.0:
            self._resets += 1
        if self._resets > 1 or self._writer is None:
            return
        frame = np.ascontiguousarray(env.render())
        lines = [
            f"t {info.get('time_s', 0.0):5.1f} s",
            f"offset {info['offset_m']:+.2f} m (est {info['estimated_offset_m']:+.2f})",
            f"speed {info['speed_kmh']:4.1f} km/h",
            f"steer {info.get('steering_rad', 0.0):+.3f} rad",
        ]
        if info.get("end_reason"):
            lines.append(f"end: {info['end_reason']}")
        scale = max(frame.shape[0] / 400, 0.35)
        for i, text in enumerate(lines):
            y = int((18 + 18 * i) * scale * 1.4)
            cv2.putText(frame, text, (6, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale * 1.4, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.putText(
                frame, text, (6, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale * 1.4, (255, 255, 255), 1, cv2.LINE_AA
            )
        self._writer.append_data(frame)
        self.frames += 1

    def close(self) -> None:
        """Finish the file and move it into place."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None  # type: ignore[assignment]  # closed: the next close() does nothing
            os.replace(self._partial, self.path)
