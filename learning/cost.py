"""The reference-learning cost (paper eq. bo_cost) of one beat, in four readings.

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
* ``mean_shift``: E = (p_mean - p_mean_base)^2 in mmHg^2, the paper's stated aim
  penalised directly. Too weak by its units: one unit of amplification moves the
  peak-to-peak by a0 ~ 1 mmHg but the mean by only ~0.1 mmHg (0.7 % of 15 mmHg), so
  at lambda = 1 the mean term is ~1 % of the amplitude term and shifts the optimum by
  ~1 % of a0, less than the scatter of J between beats.
* ``mean_rise``: the mean's rise in % of the baseline mean, weighed in units of the
  baseline amplitude (`mean_rise_energy`), so that J / a0^2 = -(A - 2)^2 - lambda r^2
  with A the amplification and r the rise [%]: lambda is dimensionless and the same at
  every rate and phantom. The learning plug-in's default (docs/figures.md: the trade-off
  curve, lambda 0.1).
"""
from __future__ import annotations

import numpy as np

from icpwb.cosim.results.beats import mean_and_amplitude

ENERGIES = ("sum", "mean", "mean_shift", "mean_rise")


def amplification(amp_mmHg: float, baseline_amp_mmHg: float) -> float:
    """Peak-to-peak ICP in multiples of the baseline's (the paper's aim: 2)."""
    return float(amp_mmHg) / float(baseline_amp_mmHg)


def mean_rise_pct(mean_mmHg: float, baseline_mean_mmHg: float) -> float:
    """Rise of the mean ICP above the baseline mean, in % of the baseline mean."""
    return 100.0 * (float(mean_mmHg) - float(baseline_mean_mmHg)) / float(baseline_mean_mmHg)


def mean_rise_energy(mean_mmHg: float, baseline_mean_mmHg: float, amp_ref_mmHg: float) -> float:
    """E of the ``mean_rise`` reading [mmHg^2]: (a0 * r)^2, r the mean rise in % of the
    baseline mean and a0 = amp_ref / 2 the baseline peak-to-peak. Weighing r by a0
    makes lambda trade one percent of mean rise against one unit of amplification."""
    return (0.5 * float(amp_ref_mmHg) * mean_rise_pct(mean_mmHg, baseline_mean_mmHg)) ** 2


def cost(p: np.ndarray, amp_ref: float, baseline_mean: float, lam: float = 0.1,
         energy: str = "mean_rise") -> float:
    """J of one beat (to be maximised)."""
    p = np.asarray(p, float)
    if p.size < 2:
        raise ValueError("a beat needs at least two ICP samples")
    mean, amp = mean_and_amplitude(p)
    dev = p - baseline_mean
    if energy == "sum":
        e = float(np.dot(dev, dev))
    elif energy == "mean":
        e = float(np.dot(dev, dev)) / p.size
    elif energy == "mean_shift":
        e = (mean - baseline_mean) ** 2
    elif energy == "mean_rise":
        e = mean_rise_energy(mean, baseline_mean, amp_ref)
    else:
        raise ValueError(f"energy must be one of {', '.join(ENERGIES)}, got '{energy}'")
    return -(amp - amp_ref) ** 2 - lam * e
