"""The pulse-shaped motor position reference of one heartbeat (the paper's Fig. 3).

After a trigger the reference waits `delay`, ramps up by `magnitude` over `rise`, holds
for `up`, ramps back to the baseline over `fall`, then dips `neg_magnitude` below the
baseline and back within `down` (a triangle), and stays at the baseline afterwards.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PulseShape:
    baseline_mm: float = 0.63
    delay_s: float = 0.06
    rise_s: float = 0.06
    up_s: float = 0.04
    fall_s: float = 0.06
    magnitude_mm: float = 1.0
    neg_magnitude_mm: float = 0.0
    down_s: float = 0.05

    def __post_init__(self) -> None:
        for name in ("delay_s", "rise_s", "up_s", "fall_s", "down_s", "magnitude_mm",
                     "neg_magnitude_mm"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"pulse {name} must be >= 0, got {getattr(self, name)}")
        if min(self.rise_s, self.fall_s) <= 0.0:
            raise ValueError("pulse rise_s and fall_s must be > 0")

    @property
    def length_s(self) -> float:
        """Total length from trigger to the end of the pulse."""
        return self.delay_s + self.rise_s + self.up_s + self.fall_s + self.down_s

    @property
    def peak_mm(self) -> float:
        return self.baseline_mm + self.magnitude_mm

    @property
    def trough_mm(self) -> float:
        return self.baseline_mm - self.neg_magnitude_mm

    def position(self, since_trigger_s):
        """Reference position [mm] at the given time(s) since the trigger (<0: baseline)."""
        s = np.asarray(since_trigger_s, dtype=float)
        knots_t = np.cumsum([0.0, self.delay_s, self.rise_s, self.up_s, self.fall_s,
                             self.down_s / 2, self.down_s / 2])
        b = self.baseline_mm
        knots_y = [b, b, self.peak_mm, self.peak_mm, b, self.trough_mm, b]
        # np.interp needs increasing knots: zero-length segments (up_s = 0) are fine as
        # repeated abscissae only if ordered, which cumsum of non-negatives guarantees.
        y = np.interp(s, knots_t, knots_y, left=b, right=b)
        return float(y) if y.ndim == 0 else y
