"""Where a run's CAPS smoothness comes from: its steering's Sm split by frequency band.

    python results/driving-quality/steering_spectrum.py RUN_FOLDER [RUN_FOLDER ...]

Reads each run's own evaluation (its step log, compacted or not), cuts every trial into the 5 s windows of the
protocol's Sm and prints, per run, the Sm of its trials (the protocol's, up to the compacted log's float16
steering) and the parts of it that each band of frequencies makes up (they sum to it). A tone weaving at the
step rate's Nyquist shows in the top band; noise spread over the spectrum in all of them. Used by notes.md to
ask what CAPS leaves of the learners' weaving.
"""

import sys
from pathlib import Path

import numpy as np

from lkbench.driving_quality import step_period_s, trial_order, windowed_spectrum
from lkbench.evaluation_logs import read_steps
from lkbench.run_folder import RunFolder

BANDS_HZ = ((0.0, 0.5), (0.5, 1.0), (1.0, 2.0), (2.0, 3.0), (3.0, 4.0), (4.0, 5.0))
"""Up to the 10 Hz step rate's Nyquist (5 Hz, itself left out of Sm's frequencies)."""


def trial_mean(per_window: np.ndarray, window_trial: np.ndarray) -> float:
    """The mean over trials of each trial's mean over its windows (the protocol's Sm of a run)."""
    _, trial = np.unique(window_trial, return_inverse=True)
    return float(np.mean(np.bincount(trial, weights=per_window) / np.bincount(trial)))


def band_parts(run: RunFolder) -> tuple[float, list[float]]:
    """The run's Sm and each band's part of it."""
    steps = read_steps(run.evaluation(), ["trial", "t", "steering"])
    order = trial_order(steps["trial"].to_numpy(), steps["t"].to_numpy())
    trial, time_s = steps["trial"].to_numpy()[order], steps["t"].to_numpy()[order]
    spectrum = windowed_spectrum(steps["steering"].to_numpy(float)[order], trial, step_period_s(trial, time_s))
    f = spectrum.frequency_hz
    parts = [trial_mean(spectrum.caps_smoothness((f >= low) & (f < high)), spectrum.trial) for low, high in BANDS_HZ]
    return trial_mean(spectrum.caps_smoothness(), spectrum.trial), parts


def main(folders: list[str]) -> None:
    print("| run | Sm (rad) | " + " | ".join(f"{low:g}-{high:g} Hz" for low, high in BANDS_HZ) + " |")
    print("|---" * (len(BANDS_HZ) + 2) + "|")
    for folder in folders:
        sm, parts = band_parts(RunFolder(folder))
        shares = " | ".join(f"{part:.5f} ({part / sm:.0%})" for part in parts)
        print(f"| {Path(folder).parent.name}/{Path(folder).name} | {sm:.5f} | {shares} |")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    np.seterr(over="ignore")  # float16 steering read back: harmless overflow warnings in pandas' formatting
    main(sys.argv[1:])
