"""A tiny lane-keeping stand-in with the benchmark's Dict spaces and an exact left-right symmetry.

The state is one lateral offset ``x`` (right +, in lane half-widths); steering moves it, a symmetric
random drift pushes it, the reward ``1 - |x|`` is left-right symmetric. Every observation entry is
built so that the state ``-x`` observes exactly :func:`~baselines.augmentation.mirror_observation`
of the state ``x``: the image and LiDAR profiles are even functions of symmetric pixel / beam
coordinates, ``pid`` is odd, and ``semantic_mirror`` holds the tokens of ``-x``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

IMAGE_SHAPE = (3, 24, 24)
BEAMS = 8
TOKENS = 6
VOCAB = 30522
EPISODE_STEPS = 32
LEFT, RIGHT, CENTRE = 2187, 2157, 2415
"""BERT ids of 'left', 'right', 'centre': the side of the lane the car is on."""


def tokens_of(x: float) -> np.ndarray:
    """(TOKENS,) int64 caption of the offset: [CLS] side magnitude [SEP] [PAD] [PAD]."""
    side = CENTRE if x == 0 else RIGHT if x > 0 else LEFT
    magnitude = 1000 + int(min(abs(x), 1.0) * 9)
    return np.array([101, side, magnitude, 102, 0, 0], dtype=np.int64)


def observation_of(x: float) -> dict[str, np.ndarray]:
    """The observation of offset ``x``; ``observation_of(-x)`` is its exact mirror image."""
    columns = np.arange(IMAGE_SHAPE[2]) - (IMAGE_SHAPE[2] - 1) / 2  # antisymmetric pixel coordinates
    rows = np.arange(IMAGE_SHAPE[1])[:, None]
    band = np.exp(-((columns - 6.0 * x) ** 2) / 8.0) * (0.5 + rows / (2 * IMAGE_SHAPE[1]))
    image = np.stack([band, band**2, np.full_like(band, 0.3)]) * 255
    angles = np.arange(BEAMS) - (BEAMS - 1) / 2  # beam 0 on the left
    lidar = 1.0 / (1.0 + (angles + 2.0 * x) ** 2)
    return {
        "image": np.round(image).astype(np.uint8),
        "lidar": lidar.astype(np.float32),
        "pid": np.array([np.clip(-x, -1.0, 1.0)], dtype=np.float32),
        "semantic": tokens_of(x),
        "semantic_mirror": tokens_of(-x),
    }


class SymmetricLaneEnv(gym.Env):
    """Keep ``x`` near 0: ``x += 0.3 * steering + N(0, 0.05)``; reward ``1 - |x|``; ends past ``|x| = 1``.

    :param keys: the observation keys to expose (a subset of :func:`observation_of`'s), which
        gives the ablations' key sets.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, keys: tuple[str, ...] = ("image", "lidar", "pid", "semantic", "semantic_mirror")):
        all_spaces = {
            "image": spaces.Box(0, 255, IMAGE_SHAPE, dtype=np.uint8),
            "lidar": spaces.Box(0.0, 1.0, (BEAMS,), dtype=np.float32),
            "pid": spaces.Box(-1.0, 1.0, (1,), dtype=np.float32),
            "semantic": spaces.Box(0, VOCAB - 1, (TOKENS,), dtype=np.int64),
            "semantic_mirror": spaces.Box(0, VOCAB - 1, (TOKENS,), dtype=np.int64),
        }
        self.keys = keys
        self.observation_space = spaces.Dict({key: all_spaces[key] for key in keys})
        self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.x = 0.0
        self.steps = 0

    def _observation(self) -> dict[str, np.ndarray]:
        full = observation_of(self.x)
        return {key: full[key] for key in self.keys}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-0.5, 0.5))
        self.steps = 0
        return self._observation(), {}

    def step(self, action: np.ndarray):
        steering = float(np.clip(action[0], -1.0, 1.0))
        self.x += 0.3 * steering + float(self.np_random.normal(0.0, 0.05))
        self.steps += 1
        terminated = abs(self.x) > 1.0
        reward = -1.0 if terminated else 1.0 - abs(self.x)
        return self._observation(), reward, terminated, self.steps >= EPISODE_STEPS, {}
