"""Small design formulas of the controller, in numpy: a Butterworth band-pass and
single-output pole placement. A run imports these instead of scipy.signal, which costs
about 0.5 s to import (a tenth of a learning run's wall time); `tests/test_design.py`
checks both against scipy.signal.
"""
from __future__ import annotations

import numpy as np


def butter_bandpass(order: int, band_hz: tuple[float, float], fs: float) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of a digital Butterworth band-pass of `order` (filter order 2*order), as
    scipy.signal.butter(order, band_hz, btype="bandpass", fs=fs): the analog prototype's
    poles on the unit circle, the low-pass to band-pass transform about the prewarped
    edges, then the bilinear transform."""
    lo, hi = (2.0 * float(f) / fs for f in band_hz)  # normalised to Nyquist
    if not (0.0 < lo < hi < 1.0) or order < 1:
        raise ValueError(f"need order >= 1 and 0 < low < high < fs/2, got {order}, {band_hz}, fs={fs}")
    w1, w2 = (4.0 * np.tan(np.pi * w / 2.0) for w in (lo, hi))  # prewarped, at fs = 2
    bw, wo = w2 - w1, np.sqrt(w1 * w2)
    proto = -np.exp(1j * np.pi * np.arange(-order + 1, order, 2) / (2 * order))
    p_lp = proto * bw / 2.0
    root = np.sqrt(p_lp ** 2 - wo ** 2)
    poles = np.concatenate([p_lp + root, p_lp - root])
    zeros = np.zeros(order)
    gain = bw ** order
    fs2 = 4.0  # 2 * fs of the normalised frequency axis
    z_d = np.concatenate([(fs2 + zeros) / (fs2 - zeros), -np.ones(order)])
    p_d = (fs2 + poles) / (fs2 - poles)
    k_d = gain * np.real(np.prod(fs2 - zeros) / np.prod(fs2 - poles))
    return np.real(k_d * np.poly(z_d)), np.real(np.poly(p_d))


def place_dual(A: np.ndarray, C: np.ndarray, poles) -> np.ndarray:
    """L such that A - L C has `poles` (one output: Ackermann's formula on the dual pair,
    L = p(A) O^-1 e_n with O the observability matrix; for one output the gain is unique)."""
    A = np.asarray(A, float)
    c = np.asarray(C, float).reshape(1, -1)
    n = A.shape[0]
    poles = np.asarray(poles, float)
    if poles.shape != (n,):
        raise ValueError(f"need {n} poles, got {poles.size}")
    O = np.vstack([c @ np.linalg.matrix_power(A, i) for i in range(n)])
    if np.linalg.matrix_rank(O) < n:
        raise ValueError("the pair (A, C) is not observable: no gain places its poles")
    coeffs = np.poly(poles)
    pA = sum(coeffs[i] * np.linalg.matrix_power(A, n - i) for i in range(n + 1))
    e_n = np.zeros(n)
    e_n[-1] = 1.0
    return pA @ np.linalg.solve(O, e_n)
