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
        # The pulse is piecewise linear through these knots; computed once, since the
        # controller evaluates it every tick (frozen dataclass: set via object.__setattr__).
        b = self.baseline_mm
        t = np.cumsum([0.0, self.delay_s, self.rise_s, self.up_s, self.fall_s,
                       self.down_s / 2, self.down_s / 2])
        y = np.array([b, b, b + self.magnitude_mm, b + self.magnitude_mm, b,
                      b - self.neg_magnitude_mm, b])
        object.__setattr__(self, "_knots", (t, y, list(zip(t[:-1], t[1:], y[:-1], y[1:]))))
        object.__setattr__(self, "_length_s",
                           self.delay_s + self.rise_s + self.up_s + self.fall_s + self.down_s)

    @property
    def length_s(self) -> float:
        """Total length from trigger to the end of the pulse."""
        return self._length_s

    @property
    def peak_mm(self) -> float:
        return self.baseline_mm + self.magnitude_mm

    @property
    def trough_mm(self) -> float:
        return self.baseline_mm - self.neg_magnitude_mm

    def position(self, since_trigger_s):
        """Reference position [mm] at the given time(s) since the trigger (<0: baseline)."""
        t, y, segments = self._knots
        if np.ndim(since_trigger_s) == 0:
            s = float(since_trigger_s)
            for t0, t1, y0, y1 in segments:
                if t0 <= s < t1:
                    return y0 + (y1 - y0) * (s - t0) / (t1 - t0)
            return self.baseline_mm
        return np.interp(since_trigger_s, t, y, left=self.baseline_mm, right=self.baseline_mm)
