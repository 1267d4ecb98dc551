"""Disturbance observer for offset-free MPC, and the periodic disturbance memory.

Augmented model (paper eq. augmented_model):
    [x; d]+ = [[A, B_d], [0, 1]] [x; d] + [B; 0] u,     y = [C, C_d] [x; d]
Two disturbance models are offered:
  * "output": B_d = 0, C_d = 1 (the paper's choice): d is an offset on the measured position;
  * "input":  B_d = B, C_d = 0: d is a current that acts like the input (friction, load).
The augmented pair must be detectable (Pannocchia & Bemporad 2007):
    rank [[I - A, -B_d], [C, C_d]] = n + n_d.
With an exact integrator in A (position = sum of velocity) the output model fails this
test: a constant position offset and a shifted position state look the same.
`detectability` reports the smallest singular value of that matrix so the choice can be
checked on the identified model. `StateObserver` estimates x alone, for the MPC without a
disturbance model.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icpwb.errors import ConfigError


class NotDetectable(ConfigError):
    """A disturbance model the measured output cannot observe (choose the other one)."""


@dataclass(frozen=True)
class DisturbanceModel:
    kind: str  # "output" | "input"
    Bd: np.ndarray  # (n,)
    Cd: float

    @classmethod
    def of(cls, kind: str, B: np.ndarray) -> "DisturbanceModel":
        B = np.asarray(B, float).ravel()
        if kind == "output":
            return cls("output", np.zeros_like(B), 1.0)
        if kind == "input":
            return cls("input", B.copy(), 0.0)
        raise ValueError(f"unknown disturbance model '{kind}' (output or input)")


def detectability(A: np.ndarray, C: np.ndarray, dm: DisturbanceModel) -> float:
    """Smallest singular value of [[I-A, -B_d],[C, C_d]] (0: the augmented pair is not detectable)."""
    n = A.shape[0]
    M = np.block([[np.eye(n) - A, -dm.Bd.reshape(n, 1)],
                  [np.asarray(C).reshape(1, n), np.array([[dm.Cd]])]])
    return float(np.linalg.svd(M, compute_uv=False)[-1])


def observer_gain(A: np.ndarray, C: np.ndarray, poles) -> np.ndarray:
    """L such that A - L C has the requested poles (pole placement on the dual pair)."""
    from .design import place_dual

    return place_dual(A, C, poles)


class StateObserver:
    """Luenberger observer of x alone, with a known constant input bias (the MPC without
    a disturbance model)."""

    def __init__(self, A, B, C, poles, bias: float = 0.0):
        self.A, self.B, self.C = np.asarray(A), np.asarray(B).ravel(), np.asarray(C).ravel()
        self.L = observer_gain(self.A, self.C, poles)
        self.z = np.zeros(2)
        self.bias = bias

    def reset(self, x0) -> None:
        self.z = np.array(x0, float)

    def update(self, u: float, y: float) -> None:
        self.z = self.A @ self.z + self.B * (u + self.bias) + self.L * (y - self.C @ self.z)

    @property
    def x(self) -> np.ndarray:
        return self.z

    @property
    def d(self) -> float:
        return self.bias


class Observer:
    """Luenberger observer of [x; d] with poles placed by scipy (pole placement on the dual)."""

    def __init__(self, A, B, C, dm: DisturbanceModel, poles=(0.5, 0.55, 0.6), tol: float = 1e-6):
        A = np.asarray(A, float)
        B = np.asarray(B, float).reshape(-1)
        C = np.asarray(C, float).reshape(1, -1)
        n = A.shape[0]
        sv = detectability(A, C, dm)
        if sv < tol:
            raise NotDetectable(f"the augmented model with the {dm.kind} disturbance is not "
                                f"detectable (smallest singular value {sv:.2e}); use the other model")
        self.Aa = np.block([[A, dm.Bd.reshape(n, 1)], [np.zeros((1, n)), np.ones((1, 1))]])
        self.Ba = np.concatenate([B, [0.0]])
        self.Ca = np.concatenate([C.ravel(), [dm.Cd]])
        self.L = observer_gain(self.Aa, self.Ca, poles)
        self.n = n
        self.dm = dm
        self.z = np.zeros(n + 1)  # updated in place: `x` is a view of it
        self._x = self.z[:n]
        # The update as one product: z+ = [Aa - L Ca, Ba, L] [z; u; y] (a tick's budget).
        self._G = np.hstack([self.Aa - np.outer(self.L, self.Ca), self.Ba[:, None], self.L[:, None]])
        self._v = np.zeros(n + 3)
        self._vz = self._v[:n + 1]

    def reset(self, x0) -> None:
        self.z[:] = 0.0
        self.z[: self.n] = x0

    def update(self, u: float, y: float) -> None:
        """One step: z+ = Aa z + Ba u + L (y - Ca z), with the measurement of this tick."""
        v = self._v
        self._vz[:] = self.z
        v[-2] = u
        v[-1] = y
        np.dot(self._G, v, out=self.z)

    @property
    def x(self) -> np.ndarray:
        return self._x

    @property
    def d(self) -> float:
        return self.z.item(self.n)


class DisturbanceMemory:
    """d_hat over one heartbeat, indexed by beat phase: ticks since the trigger at the
    beat's RR estimate.

    `record(phase, d)` stores this period's estimate d'; at a trigger `new_period()`
    returns the convergence measure of Algorithm 1, max_k |d'_k - d_k| against the memory
    d used during the period, and makes d' the memory (with gain < 1: moves the memory
    that far towards it, a forgetting factor). The measure is taken on the position:
    the difference d' - d is passed through `effect`, the response of the predicted
    position to the disturbance (for an output disturbance [1], for an input one the
    model's Markov parameters), so it is in mm whatever the form, and it does not depend
    on the gain. `predict(phase, N, period)` gives d_hat(k+i-T) for i = 0..N-1 (the
    disturbance acting on u_i), wrapping at the expected period so the preview crosses
    into the next beat. `reshape(shift, scale)` adapts the memory to a new pulse shape.

    The observer's estimate after the update at tick k has seen y(k), which reflects the
    disturbance of the step before, and its poles add a lag of their own: the caller
    records with `phase - lag` so that the memory lines up with the disturbance itself.

    When the RR estimate changes at a trigger (`new_period(rr_s)`), the memory is
    resampled from the RR it was recorded at to the new one: tick j of the next beat
    reads the phase j*dt/rr_new, i.e. the stored tick j*rr_old/rr_new (linear
    interpolation), so a memory recorded at 60 BPM lines up with a beat at 70 BPM. A
    change of less than a tick over the beat is not resampled.
    """

    def __init__(self, capacity: int = 400, gain: float = 1.0, effect=(1.0,),
                 resample: bool = True):
        if not 0.0 < gain <= 1.0:
            raise ValueError(f"memory gain must be in (0, 1], got {gain}")
        self.capacity = capacity
        self.gain = gain
        self.effect = np.asarray(effect, float).ravel()
        self.resample = resample  # False: indexed by ticks since the trigger only
        self._index_key, self._indices = None, {}
        self.clear()

    def clear(self, discard_current: bool = False) -> None:
        """Forget everything: predictions fall back to the current estimate. With
        `discard_current` (mid-beat), this beat's record is not used either."""
        self.prev = np.zeros(self.capacity)
        self.cur = np.zeros(self.capacity)
        self.cur_len = 0
        self.prev_len = 0
        self.have_prev = False
        self.convergence = float("inf")
        self.discarding = discard_current
        self.rr_s: float | None = None  # the RR estimate of the beat being recorded
        self.resamples = 0

    def record(self, phase: int, d: float) -> None:
        if 0 <= phase < self.capacity and not self.discarding:
            self.cur[phase] = d
            self.cur_len = max(self.cur_len, phase + 1)

    def new_period(self, rr_s: float | None = None) -> float:
        """A trigger: the beat just recorded becomes the memory; `rr_s` is the RR estimate
        for the beat that starts (None: unknown, nothing is resampled)."""
        rr_old, self.rr_s = self.rr_s, rr_s
        if self.discarding:
            self.discarding = False
            return self.convergence
        n = min(self.cur_len, self.prev_len) if self.have_prev else 0
        # Beyond what the last period covered, hold its final value.
        if self.cur_len:
            self.cur[self.cur_len:] = self.cur[self.cur_len - 1]
        if n:
            change = np.convolve(self.cur[:n] - self.prev[:n], self.effect)[:n]
            self.convergence = float(np.max(np.abs(change)))
        else:
            self.convergence = float("inf")
        if n and self.gain < 1.0:
            # Average over beats: the stored sequence moves towards the new estimate by
            # `gain`, which filters the beat-to-beat noise of d_hat.
            self.cur[:n] = self.prev[:n] + self.gain * (self.cur[:n] - self.prev[:n])
        self.prev, self.cur = self.cur, self.prev
        self.prev_len, self.cur_len = self.cur_len, 0
        self.have_prev = self.prev_len > 0
        if self.resample and self.have_prev and rr_old and rr_s and rr_old != rr_s:
            self._resample(rr_old / rr_s)
        return self.convergence

    def _resample(self, ratio: float) -> None:
        """Stored tick j -> j*ratio: the memory at the new RR (its length follows). A
        change of less than one tick over the beat is left alone: at a constant rate the
        RR estimate jitters by a sample, and interpolating would only blur the memory."""
        n = self.prev_len
        new_len = min(max(int(round(n / ratio)), 1), self.capacity)
        if new_len == n:
            return
        src = np.minimum(np.arange(new_len) * ratio, n - 1)
        vals = np.interp(src, np.arange(n), self.prev[:n])
        self.prev[:new_len] = vals
        self.prev[new_len:] = vals[-1]
        self.prev_len = new_len
        self.resamples += 1

    def rest_level(self, tail: int = 20) -> float:
        """The memory's level at rest: the median over the end of the stored beat."""
        return float(np.median(self.prev[max(self.prev_len - tail, 0):self.prev_len]))

    def reshape(self, shift: int, scale: float) -> None:
        """A new pulse shape: the memory is delayed by `shift` ticks and its deviation from
        the rest level scaled by `scale` (the ratio of the magnitudes; 0 leaves the rest
        level alone), so the next beat does not replay the disturbance of the old pulse."""
        if not self.have_prev:
            return
        n, rest = self.prev_len, self.rest_level()
        idx = np.arange(n) - shift
        old = np.where((idx >= 0) & (idx < n), self.prev[np.clip(idx, 0, n - 1)], rest)
        self.prev[:n] = rest + scale * (old - rest)
        self.prev[n:] = self.prev[n - 1]

    def predict(self, phase: int, N: int, period: int | None, out: np.ndarray, fallback: float) -> None:
        if not self.have_prev:
            out[:] = fallback
            return
        if phase + N <= self.prev_len and (not period or phase + N <= period):
            out[:] = self.prev[phase:phase + N]  # no wrap, no hold: a slice
            return
        self.prev.take(self._index(phase, N, period), out=out, mode="clip")

    def _index(self, phase: int, N: int, period: int | None) -> np.ndarray:
        """The stored ticks that `predict` reads at `phase`: wrapped at the period, held
        at the last one; kept per phase until the period or the stored length changes."""
        key = (N, period, self.prev_len)
        if key != self._index_key:
            self._index_key, self._indices = key, {}
        idx = self._indices.get(phase)
        if idx is None:
            idx = phase + np.arange(N)
            if period:
                idx %= max(period, 1)
            np.minimum(idx, self.prev_len - 1, out=idx)
            self._indices[phase] = idx
        return idx
