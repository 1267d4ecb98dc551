"""Per-beat statistics of a pressure trace: the one place they are computed.

A beat runs from one R peak (or trigger) to the next; its mean and peak-to-peak are
what the metrics, the `/beats` table, the calibration checks and the learning cost use.
"""
from __future__ import annotations

import numpy as np


def mean_and_amplitude(p: np.ndarray) -> tuple[float, float]:
    """(mean, peak-to-peak) of one beat's samples."""
    p = np.asarray(p, float)
    return float(p.mean()), float(p.max() - p.min())


def r_peaks(time: np.ndarray, ecg: np.ndarray, min_rr_s: float = 0.3) -> np.ndarray:
    """Offline R-peak times of a recorded ECG (for per-beat tables, not for control)."""
    from scipy.signal import find_peaks  # scipy.signal costs ~0.5 s to import: only here

    if ecg.size < 3 or not np.isfinite(ecg).all() or np.ptp(ecg) == 0:
        return np.empty(0)
    dt = float(np.median(np.diff(time)))
    peaks, _ = find_peaks(ecg, height=ecg.min() + 0.6 * np.ptp(ecg),
                          distance=max(1, int(min_rr_s / dt)))
    return time[peaks]


def per_beat(time: np.ndarray, x: np.ndarray, beats: np.ndarray) -> dict[str, np.ndarray]:
    """Start time, mean and peak-to-peak of x over [beat k, beat k+1)."""
    rows = []
    for a, b in zip(beats[:-1], beats[1:]):
        m = (time >= a) & (time < b)
        if m.any():
            rows.append((a, *mean_and_amplitude(x[m])))
    table = np.array(rows, dtype=float).reshape(-1, 3)
    return {"start_s": table[:, 0], "mean": table[:, 1], "amp": table[:, 2]}
