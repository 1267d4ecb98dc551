"""The reference-learning cost (paper eq. bo_cost) of one beat.

    J(theta) = -(p_amp - p_amp_ref)^2 - lambda * E,    E = sum_i p_i^2 over one beat,

with p_i the ICP sample's deviation from the baseline mean measured before actuation
and p_amp_ref twice the baseline peak-to-peak amplitude. `energy="sum"` is the equation
to the letter. Its size depends on how many samples a beat has (100 at 60 BPM with the
100 Hz controller) and on the natural waveform, whose own energy (about 7 mmHg^2 per
beat here) outweighs the amplitude term: with it, the best J is no actuation at all
(see the README). `energy="mean"` divides E by the number of samples (lambda per sample),
which keeps the trade-off the paper describes and is the default of the scenarios.
"""
from __future__ import annotations

import numpy as np

from cosim.beats import mean_and_amplitude


def cost(p: np.ndarray, amp_ref: float, baseline_mean: float, lam: float = 1.0,
         energy: str = "mean") -> float:
    """J of one beat (to be maximised)."""
    p = np.asarray(p, float)
    if p.size < 2:
        raise ValueError("a beat needs at least two ICP samples")
    _, amp = mean_and_amplitude(p)
    dev = p - baseline_mean
    e = float(np.dot(dev, dev))
    if energy == "mean":
        e /= p.size
    elif energy != "sum":
        raise ValueError(f"energy must be 'sum' or 'mean', got '{energy}'")
    return -(amp - amp_ref) ** 2 - lam * e
