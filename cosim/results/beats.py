"""Per-beat statistics of a pressure trace: the one place they are computed.

A beat runs from one R peak (or trigger) to the next; its mean and peak-to-peak are
what the metrics, the `/beats` table, the calibration checks and the learning cost use,
and its clinical waveform metrics (AMP, P2/P1) come from icpwb.cosim.results.waveform.
"""
from __future__ import annotations

import numpy as np

from .waveform import beat_waves

# The /beats columns, in order: (name, unit). p2p: peak-to-peak; amp: first-harmonic
# amplitude (AMP); p1_s, p2_s: the P1 and P2 peaks' times after the beat's start.
COLUMNS = (("start_s", "s"), ("mean", "mmHg"), ("p2p", "mmHg"), ("amp", "mmHg"),
           ("p2_p1", "1"), ("p1_s", "s"), ("p2_s", "s"))


def mean_and_p2p(p: np.ndarray) -> tuple[float, float]:
    """(mean, peak-to-peak) of one beat's samples."""
    p = np.asarray(p, float)
    return float(p.mean()), float(p.max() - p.min())


def peaks(x: np.ndarray, height: float, distance: int) -> np.ndarray:
    """Indices of local maxima of x at or above `height`, at least `distance` samples
    apart (the higher kept), in order: scipy.signal.find_peaks(x, height=, distance=),
    the same indices (a flat peak gives its middle, left-biased; ties in scipy's order),
    without scipy.signal's 0.5 s import in every run."""
    x = np.asarray(x, float)
    if x.size < 3:
        return np.empty(0, dtype=np.intp)
    starts = np.flatnonzero(np.concatenate(([True], x[1:] != x[:-1])))  # runs of equal values
    ends = np.concatenate((starts[1:], [x.size])) - 1
    v = x[starts]
    inner = np.arange(1, v.size - 1)
    top = inner[(v[inner - 1] < v[inner]) & (v[inner + 1] < v[inner])]
    i = ((starts[top] + ends[top]) // 2).astype(np.intp)
    i = i[x[i] >= height]
    if distance <= 1 or i.size < 2:
        return i
    keep = np.ones(i.size, bool)
    for j in np.argsort(x[i])[::-1]:  # highest first; it removes its near neighbours
        if keep[j]:
            k = j - 1
            while k >= 0 and i[j] - i[k] < distance:
                keep[k] = False
                k -= 1
            k = j + 1
            while k < i.size and i[k] - i[j] < distance:
                keep[k] = False
                k += 1
    return i[keep]


def r_peaks(time: np.ndarray, ecg: np.ndarray, min_rr_s: float = 0.3) -> np.ndarray:
    """Offline R-peak times of a recorded ECG (for per-beat tables, not for control)."""
    if ecg.size < 3 or not np.isfinite(ecg).all() or np.ptp(ecg) == 0:
        return np.empty(0)
    dt = float(np.median(np.diff(time)))
    return time[peaks(ecg, ecg.min() + 0.6 * np.ptp(ecg), max(1, int(min_rr_s / dt)))]


def per_beat(time: np.ndarray, x: np.ndarray, beats: np.ndarray) -> dict[str, np.ndarray]:
    """The `COLUMNS` of x over each beat [beat k, beat k+1) that holds samples (time sorted)."""
    time, x = np.asarray(time, float), np.asarray(x, float)
    rows = []
    for a, b in zip(beats[:-1], beats[1:]):
        lo, hi = np.searchsorted(time, a, "left"), np.searchsorted(time, b, "left")
        if hi > lo:
            rows.append((a, *mean_and_p2p(x[lo:hi]), *beat_waves(time, x, a, b)))
    table = np.array(rows, dtype=float).reshape(-1, len(COLUMNS))
    return {name: table[:, k] for k, (name, _) in enumerate(COLUMNS)}
