"""PID baseline: position PID on the current, with filtered derivative, output limits
and anti-windup by conditional integration (the integrator stops while saturated in
the direction of the error).

Tuning rule (`simc_tuning`, Skogestad's SIMC rules, J. Process Control 13, 2003), from
the identified continuous model x'' = -k x - a x' + b u with an effective delay theta
(half a sample for the zero-order hold plus one sample of computation) and a
closed-loop time constant tau_c:
  * k > 0 (the balloon's spring, a second-order lag G = K/((t1 s+1)(t2 s+1)), K = b/k):
        Kc = t1 / (K (tau_c + theta)),  tau_I = min(t1, 4 (tau_c + theta)),  tau_D = t2;
  * k = 0 (a damped integrator, G = k'/(s (t s + 1)), k' = b/a):
        Kc = 1 / (k' (tau_c + theta)),  tau_I = 4 (tau_c + theta),  tau_D = t.
These are series-form gains, converted to the parallel form used here. A conservative
tau_c (default 0.1 s, several times theta) keeps the loop calm under changing
conditions, as the paper's baseline was: it lags the 60 ms ramps by design.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PIDGains:
    kp: float  # A/mm
    ti: float  # s
    td: float  # s
    tf: float  # s, derivative filter time constant


def damped_integrator(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[float, float]:
    """(a, b) of x'' = -a x' + b u from a discrete (A, B) in (position, velocity) coordinates.

    The velocity row of a ZOH discretisation is v+ = exp(-a dt) v + b (1 - exp(-a dt))/a u."""
    beta = float(A[1, 1])
    if not 0.0 < beta < 1.0:
        raise ValueError(f"identified velocity pole {beta:.4g} is not in (0, 1): not a damped integrator")
    a = -np.log(beta) / dt
    b = float(np.ravel(B)[1]) * a / (1.0 - beta)
    return a, b


def simc_tuning(a: float, b: float, dt: float, tau_c: float = 0.1, k: float = 0.0) -> PIDGains:
    """SIMC gains for x'' = -k x - a x' + b u, converted to the parallel form used by `PID`."""
    theta = 1.5 * dt
    if k > 0.0:
        disc = a * a - 4.0 * k
        if disc <= 0.0:
            raise ValueError("an underdamped identified model: SIMC's second-order rule does not apply")
        p1, p2 = (a - np.sqrt(disc)) / 2.0, (a + np.sqrt(disc)) / 2.0  # poles -p1, -p2
        t1, t2, gain = 1.0 / p1, 1.0 / p2, b / k
        kc = t1 / (gain * (tau_c + theta))
        ti = min(t1, 4.0 * (tau_c + theta))
        td = t2
    else:
        kc = 1.0 / ((b / a) * (tau_c + theta))
        ti = 4.0 * (tau_c + theta)
        td = 1.0 / a
    # series -> parallel: Kp = Kc (1 + td/ti), Ti = ti + td, Td = ti td / (ti + td)
    f = 1.0 + td / ti
    return PIDGains(kp=kc * f, ti=ti * f, td=td / f, tf=max(td / f / 10.0, dt))


class PID:
    def __init__(self, gains: PIDGains, dt: float, u_limits=(-10.0, 10.0)):
        self.g, self.dt, self.lo, self.hi = gains, dt, u_limits[0], u_limits[1]
        self.reset()

    def reset(self) -> None:
        self.i = 0.0
        self.d = 0.0
        self.prev_y: float | None = None

    def step(self, r: float, y: float) -> float:
        g, dt = self.g, self.dt
        e = r - y
        # Derivative on the measurement (no kick at reference steps), first-order filtered.
        dy = 0.0 if self.prev_y is None else (y - self.prev_y) / dt
        self.prev_y = y
        alpha = dt / (g.tf + dt)
        self.d += alpha * (-g.td * dy - self.d)
        u_unsat = g.kp * (e + self.i / g.ti + self.d)
        u = float(np.clip(u_unsat, self.lo, self.hi))
        if u == u_unsat or np.sign(e) != np.sign(u_unsat):
            self.i += e * dt
        return u
