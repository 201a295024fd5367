"""Driving quality of each trial from its per-step log: how smoothly it steers and how closely it follows.

Smoothness: the steering rate, the CAPS smoothness of the steering (Mysore et al., ICRA 2021) and the
lateral jerk. Following: the time headway and the time to collision to the car ahead in the ego's lane,
from the logged leader gap and speed. Every function takes columns sorted by trial, then time
(:func:`trial_order` gives the order), with ``trial_row`` each step's trial (its row in the episode log),
and returns per-trial values that :mod:`lkbench.metrics` turns into sums, so that a bootstrap resample
of whole trials resamples them with the other metrics.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = [
    "SMOOTHNESS_WINDOW_S",
    "SHORT_HEADWAY_S",
    "trial_order",
    "step_period_s",
    "derivative_squares",
    "WindowedSpectrum",
    "windowed_spectrum",
    "caps_smoothness",
    "Following",
    "following",
]

SMOOTHNESS_WINDOW_S = 5.0
"""CAPS smoothness is taken over windows of this length: Sm shrinks as a signal gets longer (a tone's by
1 / n, noise's by 1 / sqrt(n)), so trials that end early are compared over the same length as the others
(CAPS compared episodes cut to one length). 5 s: 50 steps at 10 Hz, down to 0.2 Hz."""
SHORT_HEADWAY_S = 1.0
"""``headway_under_1s_share`` counts the time spent under this headway (half the common 2 s rule)."""


def trial_order(trial_row: np.ndarray, time_s: np.ndarray) -> np.ndarray:
    """The step order sorted by trial, then time (a log is usually in it already)."""
    return np.lexsort((time_s, trial_row))


def step_period_s(trial_row: np.ndarray, time_s: np.ndarray) -> float:
    """The logged step period (s): the median time between two steps of one trial; NaN without two."""
    steps = np.diff(time_s)[trial_row[1:] == trial_row[:-1]]
    steps = steps[steps > 0]
    return float(np.median(steps)) if len(steps) else float("nan")


def derivative_squares(
    values: np.ndarray, time_s: np.ndarray, trial_row: np.ndarray, order: int, n_trials: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per trial: the sum of squares of the ``order``-th time derivative of ``values`` and how many there are.

    Each derivative is a finite difference between neighbouring samples, placed at their mid-time, so
    the ``order``-th needs ``order + 1`` consecutive samples of one trial: ``order`` = 1 on the steering
    angle (rad) gives the steering rate (rad/s), ``order`` = 3 on the lateral offset (m) the lateral
    jerk (m/s^3).

    :param values: one value per step, sorted by trial then time; ``time_s`` its time (s).
    :param trial_row: each step's trial, ``0 .. n_trials - 1``.
    :param order: which derivative.
    :return: ``(sum_of_squares, count)``, each ``(n_trials,)``.
    """
    derivative, at_s = values.astype(float), time_s.astype(float)
    with np.errstate(divide="ignore", invalid="ignore"):  # across trials the step can be 0; dropped below
        for _ in range(order):
            derivative = np.diff(derivative) / np.diff(at_s)
            at_s = (at_s[1:] + at_s[:-1]) / 2
    # Sorted by trial: the first and the last of the order + 1 samples in one trial puts all in it.
    owner = trial_row[order:]
    keep = (owner == trial_row[: len(trial_row) - order]) & np.isfinite(derivative)
    squares = np.bincount(owner[keep], weights=derivative[keep] ** 2, minlength=n_trials)
    return squares, np.bincount(owner[keep], minlength=n_trials).astype(float)


class WindowedSpectrum(NamedTuple):
    """The amplitude spectra of a signal cut into windows of one length, each window in one trial."""

    amplitude: np.ndarray
    """``(windows, n)``: 2 |FFT| / N of each window's N samples at its first n = N // 2 frequencies."""
    frequency_hz: np.ndarray
    """``(n,)``: i fs / N, i = 0 .. n - 1 (Nyquist left out)."""
    trial: np.ndarray
    """``(windows,)``: the trial of each window."""
    step_s: float
    """The step period (s): the sample rate fs is 1 / step_s."""

    def caps_smoothness(self, frequencies: np.ndarray | slice = slice(None)) -> np.ndarray:
        """``(windows,)``: each window's CAPS Sm (see :func:`caps_smoothness`), or the part of it that the
        ``frequencies`` (an index or mask into ``frequency_hz``) make up; the parts of a partition sum to Sm."""
        n = len(self.frequency_hz)
        return 2.0 / (n / self.step_s) * (self.amplitude[:, frequencies] @ self.frequency_hz[frequencies])


def windowed_spectrum(
    signal: np.ndarray, trial_row: np.ndarray, step_s: float, window_s: float = SMOOTHNESS_WINDOW_S
) -> WindowedSpectrum:
    """The spectra of ``signal`` over each trial's whole windows of ``window_s`` (a trial's first step,
    then every N = round(window_s / step_s) steps; the steps after its last whole window are left out).

    :param signal: one value per step, sorted by trial then time.
    :param trial_row: each step's trial.
    :param step_s: the step period (s); with it NaN, or under two steps a window, there are no windows.
    """
    width = int(round(window_s / step_s)) if np.isfinite(step_s) else 0
    n = width // 2
    if width < 2:
        return WindowedSpectrum(np.zeros((0, n)), np.zeros(n), np.zeros(0, dtype=trial_row.dtype), step_s)
    starts = np.flatnonzero(np.r_[True, trial_row[1:] != trial_row[:-1]])
    windows = np.diff(np.r_[starts, len(trial_row)]) // width
    # Where each trial's windows start: its first step, then every `width` steps.
    before = np.repeat(np.cumsum(windows) - windows, windows)
    first = np.repeat(starts, windows) + width * (np.arange(windows.sum()) - before)
    cut = signal[first[:, None] + np.arange(width)]
    amplitude = 2.0 / width * np.abs(np.fft.rfft(cut, axis=1)[:, :n])
    trial = np.repeat(trial_row[starts], windows)
    return WindowedSpectrum(amplitude, np.arange(n) / (width * step_s), trial, step_s)


def caps_smoothness(
    steering_rad: np.ndarray,
    trial_row: np.ndarray,
    n_trials: int,
    step_s: float,
    window_s: float = SMOOTHNESS_WINDOW_S,
) -> np.ndarray:
    """Per trial: the CAPS smoothness Sm of the steering angle, the mean over the trial's whole windows.

    CAPS (Mysore et al., "Regularizing action policies for smooth control with reinforcement
    learning", ICRA 2021) defines Sm = 2 / (n fs) * sum_i M_i f_i over the spectrum of an action
    signal: M_i the amplitude (2 |FFT| / N of N samples) of the frequency f_i (Hz), n the number of
    frequencies f_i = i fs / N, i = 0 .. n - 1 (n = N // 2: Nyquist left out, as in the authors' code,
    whose f_i are spread evenly from 0 to Nyquist instead, slightly off the FFT's own), fs the sample
    rate (Hz). It is the mean over the spectrum of each amplitude times its frequency as a
    fraction of Nyquist (2 f_i / fs): lower is smoother, a constant steering scores 0, and the unit is
    the signal's, radians here (not Hz: the frequency is normalised). A steering of amplitude A at
    f0 = k fs / N scores A (2 f0 / fs) / n. Sm falls with N (see :data:`SMOOTHNESS_WINDOW_S`), so each
    trial is cut into windows of ``window_s`` (:func:`windowed_spectrum`) and its windows' Sm averaged;
    a trial shorter than one window has none (NaN).

    :param steering_rad: the steering angle of every step, sorted by trial then time.
    :param trial_row: each step's trial, ``0 .. n_trials - 1``.
    :param step_s: the step period (s): fs = 1 / step_s.
    :return: ``(n_trials,)``, NaN for trials shorter than one window.
    """
    spectrum = windowed_spectrum(steering_rad, trial_row, step_s, window_s)
    if len(spectrum.frequency_hz) < 1:
        return np.full(n_trials, np.nan)
    sm = spectrum.caps_smoothness()
    counts = np.bincount(spectrum.trial, minlength=n_trials)
    with np.errstate(invalid="ignore"):
        return np.bincount(spectrum.trial, weights=sm, minlength=n_trials) / counts


class Following(NamedTuple):
    """How closely each trial followed the car ahead in its lane: ``(n_trials,)`` arrays."""

    min_headway_s: np.ndarray
    """The shortest time headway; inf for a trial that never had a finite one."""
    short_steps: np.ndarray
    """Steps under the short headway."""
    min_ttc_s: np.ndarray
    """The shortest time to collision; inf for a trial that never closed in."""
    led: np.ndarray
    """Whether the trial had a leader at some step."""


def following(
    gap_m: np.ndarray,
    leader_speed_mps: np.ndarray,
    ego_speed_mps: np.ndarray,
    trial_row: np.ndarray,
    n_trials: int,
    short_s: float = SHORT_HEADWAY_S,
) -> Following:
    """Per trial: the shortest time headway, the steps under ``short_s`` of headway, the shortest time to collision.

    Time headway = gap / ego speed (s): how long the ego takes to reach where the leader is now. Time
    to collision = gap / closing speed (ego minus leader), only while closing in (> 0). A gap logged
    negative (the two overlap) counts as 0. Steps without a leader (NaN gap) have neither; a stopped
    ego has an infinite headway and a leader that is not closed on no time to collision.

    :param gap_m: bumper to bumper to the leader (m), NaN without one; ``leader_speed_mps`` its speed,
        ``ego_speed_mps`` the ego's, every step.
    """
    gap = np.maximum(gap_m, 0.0)
    closing_mps = ego_speed_mps - leader_speed_mps
    with np.errstate(divide="ignore", invalid="ignore"):
        headway_s = gap / ego_speed_mps
        ttc_s = np.where(closing_mps > 0, gap / closing_mps, np.inf)
    min_headway_s = np.full(n_trials, np.inf)
    has = np.isfinite(headway_s)
    np.minimum.at(min_headway_s, trial_row[has], headway_s[has])
    min_ttc_s = np.full(n_trials, np.inf)
    has = np.isfinite(ttc_s)
    np.minimum.at(min_ttc_s, trial_row[has], ttc_s[has])
    short_steps = np.bincount(trial_row, weights=(headway_s < short_s), minlength=n_trials)
    led = np.bincount(trial_row, weights=np.isfinite(gap), minlength=n_trials) > 0
    return Following(min_headway_s, short_steps, min_ttc_s, led)
