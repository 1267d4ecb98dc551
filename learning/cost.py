"""The reference-learning cost (paper eq. bo_cost) of one beat, in three readings.

    J(theta) = -(p_amp - p_amp_ref)^2 - lambda * E

with p_amp_ref twice the baseline peak-to-peak amplitude and p_i the ICP sample's
deviation from the baseline mean measured before actuation (the paper's E is "the energy
of the ICP signal", there "to prevent any increase in the mean ICP"). `energy` says
which E:

* ``sum``: E = sum_i p_i^2 over the beat, the equation to the letter. Its size grows with
  the samples per beat (100 at 60 BPM with the 100 Hz controller), and the resting
  waveform's own energy (about 7 mmHg^2 per beat here) outweighs the amplitude term:
  the best J is then hardly any actuation (see the README).
* ``mean``: E = mean_i p_i^2 (lambda per sample). The amplitude itself costs energy, so
  the optimum lies below doubling by construction (A* ~ 2 a0 / (1 + k)).
* ``mean_shift``: E = (p_mean - p_mean_rest)^2, the paper's stated aim penalised
  directly: the mean may not rise, the amplitude is free. The scenarios' default.
  p_mean_rest is the mean at rest just before the scored beats (`rest_mean`; the
  baseline mean without it): CSF drains through R_out over minutes, so the resting
  level drifts during learning, and a rise is a rise above the current resting level.
"""
from __future__ import annotations

import numpy as np

from icpwb.cosim.results.beats import mean_and_p2p

ENERGIES = ("sum", "mean", "mean_shift")


def amplification(p2p_mmHg: float, baseline_p2p_mmHg: float) -> float:
    """An amplitude in multiples of the baseline's (the paper's aim: 2 for peak-to-peak)."""
    return float(p2p_mmHg) / float(baseline_p2p_mmHg)


def mean_rise_pct(mean_mmHg: float, baseline_mean_mmHg: float) -> float:
    """Rise of the mean ICP above the baseline mean, in % of the baseline mean."""
    return 100.0 * (float(mean_mmHg) - float(baseline_mean_mmHg)) / float(baseline_mean_mmHg)


def cost(p: np.ndarray, amp_ref: float, baseline_mean: float, lam: float = 1.0,
         energy: str = "mean_shift", rest_mean: float | None = None) -> float:
    """J of one beat (to be maximised); `rest_mean`: the mean_shift reference (see above)."""
    p = np.asarray(p, float)
    if p.size < 2:
        raise ValueError("a beat needs at least two ICP samples")
    mean, amp = mean_and_p2p(p)
    dev = p - baseline_mean
    if energy == "sum":
        e = float(np.dot(dev, dev))
    elif energy == "mean":
        e = float(np.dot(dev, dev)) / p.size
    elif energy == "mean_shift":
        e = (mean - (baseline_mean if rest_mean is None else rest_mean)) ** 2
    else:
        raise ValueError(f"energy must be one of {', '.join(ENERGIES)}, got '{energy}'")
    return -(amp - amp_ref) ** 2 - lam * e
