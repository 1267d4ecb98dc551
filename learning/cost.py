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
* ``mean_shift``: E = (p_mean - p_mean_rest)^2 in mmHg^2, the paper's stated aim
  penalised directly. Too weak by its units: one unit of amplification moves the
  peak-to-peak by a0 ~ 1 mmHg but the mean by only ~0.1 mmHg (0.7 % of 15 mmHg), so
  at lambda = 1 the mean term is ~1 % of the amplitude term and shifts the optimum by
  ~1 % of a0, less than the scatter of J between beats.
* ``mean_rise``: the mean's rise in % of the baseline mean, weighed in units of the
  baseline amplitude (`mean_rise_energy`), so that J / a0^2 = -(A - 2)^2 - lambda r^2
  with A the amplification and r the rise [%]: lambda is dimensionless and the same at
  every rate and phantom. The learning plug-in's default (docs/figures.md: the trade-off
  curve, lambda 0.1).

p_mean_rest, the reference of both mean readings, is the mean at rest just before the
scored beats (`rest_mean`; the baseline mean without it): CSF drains through R_out over
minutes, so the resting level drifts during learning, and a rise is a rise above the
current resting level. ``sum`` and ``mean`` measure against the initial baseline.

Waveform targets (`Target`, the scenario's `learning.targets`) generalise the amplitude
term to a weighted set of squared errors, each in its metric's own unit:

    J = -sum_k w_k (m_k - r_k)^2 - lambda * E

* ``p2p``: peak-to-peak [mmHg], r = value x the baseline's (value 2: the paper's term);
* ``amp``: first-harmonic amplitude AMP [mmHg] (icpwb.cosim.results.waveform), r = value
  x the baseline's AMP;
* ``p2_p1``: the ratio of the tidal to the percussion peak [1], r = value (absolute). A
  beat where P1 or P2 is not found scores as if off by `MISSING_RATIO_ERROR`.
"""
from __future__ import annotations

import numpy as np

from dataclasses import dataclass

from icpwb.cosim.results.beats import mean_and_p2p
from icpwb.cosim.results.waveform import first_harmonic_amplitude, p2_p1_ratio

ENERGIES = ("sum", "mean", "mean_shift", "mean_rise")
METRICS = ("p2p", "amp", "p2_p1")
RELATIVE = ("p2p", "amp")  # targets in multiples of the baseline's value
# A lost P1/P2 must cost more than any ratio the pulse reaches (0.5-2 here), or the
# optimiser learns to erase the peaks instead of shaping them.
MISSING_RATIO_ERROR = 1.0


@dataclass(frozen=True)
class Target:
    """One waveform term: metric, target value (relative for p2p/amp) and weight."""
    metric: str
    value: float
    weight: float = 1.0

    def __post_init__(self) -> None:
        if self.metric not in METRICS:
            raise ValueError(f"target metric must be one of {', '.join(METRICS)}, got '{self.metric}'")
        if not (np.isfinite(self.value) and self.value > 0):
            raise ValueError(f"target {self.metric}: value must be a finite number > 0, got {self.value}")
        if not (np.isfinite(self.weight) and self.weight > 0):
            raise ValueError(f"target {self.metric}: weight must be a finite number > 0, got {self.weight}")


PAPER_TARGETS = (Target("p2p", 2.0),)  # -(p2p - 2 p2p_base)^2: eq. bo_cost


def beat_amp(p: np.ndarray, dt: float) -> float:
    """AMP [mmHg] of one beat's samples p taken every dt seconds (the beat is len(p)*dt long)."""
    p = np.asarray(p, float)
    t = np.arange(p.size) * dt
    return first_harmonic_amplitude(t, p, 0.0, p.size * dt)


def beat_metrics(p: np.ndarray, dt: float) -> dict[str, float]:
    """The waveform metrics of one beat (samples from its trigger): p2p, amp, p2_p1, mean."""
    p = np.asarray(p, float)
    mean, p2p = mean_and_p2p(p)
    return {"mean": mean, "p2p": p2p, "amp": beat_amp(p, dt), "p2_p1": p2_p1_ratio(p)}


def target_error(target: Target, measured: float, baseline: float) -> float:
    """m_k - r_k of one term (baseline: the metric's baseline value, used by p2p/amp)."""
    ref = target.value * baseline if target.metric in RELATIVE else target.value
    if not np.isfinite(measured):
        if target.metric == "p2_p1":
            return MISSING_RATIO_ERROR
        raise ValueError(f"target {target.metric}: the beat's value is not finite")
    return float(measured) - ref


def waveform_term(targets, measured: dict[str, float], baseline: dict[str, float]) -> float:
    """sum_k w_k (m_k - r_k)^2 over the targets."""
    return float(sum(t.weight * target_error(t, measured[t.metric], baseline.get(t.metric, np.nan)) ** 2
                     for t in targets))


def energy_term(p: np.ndarray, mean: float, baseline_mean: float, energy: str,
                amp_ref: float, rest_mean: float | None = None) -> float:
    """E of the cost (see the module docstring); amp_ref: the amplitude term's target
    peak-to-peak, which weighs the ``mean_rise`` reading; rest_mean: the mean readings'
    reference (None: the baseline mean)."""
    dev = p - baseline_mean
    ref = baseline_mean if rest_mean is None else rest_mean
    if energy == "sum":
        return float(np.dot(dev, dev))
    if energy == "mean":
        return float(np.dot(dev, dev)) / p.size
    if energy == "mean_shift":
        return (mean - ref) ** 2
    if energy == "mean_rise":
        return mean_rise_energy(mean, ref, amp_ref)
    raise ValueError(f"energy must be one of {', '.join(ENERGIES)}, got '{energy}'")


def amplification(p2p_mmHg: float, baseline_p2p_mmHg: float) -> float:
    """An amplitude in multiples of the baseline's (the paper's aim: 2 for peak-to-peak)."""
    return float(p2p_mmHg) / float(baseline_p2p_mmHg)


def mean_rise_pct(mean_mmHg: float, baseline_mean_mmHg: float) -> float:
    """Rise of the mean ICP above the baseline mean, in % of the baseline mean."""
    return 100.0 * (float(mean_mmHg) - float(baseline_mean_mmHg)) / float(baseline_mean_mmHg)


def mean_rise_energy(mean_mmHg: float, baseline_mean_mmHg: float, amp_ref_mmHg: float) -> float:
    """E of the ``mean_rise`` reading [mmHg^2]: (a0 * r)^2, r the mean rise in % of the
    baseline mean and a0 = amp_ref / 2 the baseline peak-to-peak. Weighing r by a0
    makes lambda trade one percent of mean rise against one unit of amplification."""
    return (0.5 * float(amp_ref_mmHg) * mean_rise_pct(mean_mmHg, baseline_mean_mmHg)) ** 2


def cost(p: np.ndarray, amp_ref: float, baseline_mean: float, lam: float = 0.1,
         energy: str = "mean_rise", rest_mean: float | None = None) -> float:
    """J of one beat (to be maximised), the paper's amplitude term; `rest_mean`: the mean
    readings' reference (see above)."""
    p = np.asarray(p, float)
    if p.size < 2:
        raise ValueError("a beat needs at least two ICP samples")
    mean, amp = mean_and_p2p(p)
    return -(amp - amp_ref) ** 2 - lam * energy_term(p, mean, baseline_mean, energy, amp_ref, rest_mean)


def target_cost(p: np.ndarray, dt: float, targets, baseline: dict[str, float], lam: float = 0.1,
                energy: str = "mean_rise", measured: dict[str, float] | None = None) -> float:
    """J of one beat with waveform targets; baseline holds the baseline's mean, p2p and amp
    (and `rest_mean`, the mean readings' reference, when measured).
    `measured`: the beat's `beat_metrics`, when the caller has them already."""
    p = np.asarray(p, float)
    if p.size < 2:
        raise ValueError("a beat needs at least two ICP samples")
    m = beat_metrics(p, dt) if measured is None else measured
    return -waveform_term(targets, m, baseline) - lam * energy_term(p, m["mean"], baseline["mean"], energy,
                                                    2.0 * baseline.get("p2p", np.nan),
                                                    baseline.get("rest_mean"))
