"""Output-tracking linear MPC as a condensed QP, set up once and updated every tick.

Prediction model (identified, never the FMU's parameters):
    x_{i+1} = A x_i + B u_i + B_d d_i,   y_i = C x_i + C_d d_i,   x_0 = x_hat(k)
Cost over the horizon (i = 1..N; x_0 cannot be influenced, and u_{N-1} acts on x_N):
    sum_i (y_i - r_{k+i})^2 + eps * sum_i u_i^2         (eps only makes H strictly convex)
Constraints: input box hard; state box (position, velocity) soft with an exact L1
penalty on slacks s >= 0, so the QP is always feasible and the solution equals the hard
one whenever that is feasible (penalty above the largest multiplier).

Decision vector z = [u_0..u_{N-1}, s_pos_1..N, s_vel_1..N]. Everything that depends
only on (A, B, N) is built once; a tick updates the linear term and the constraint
bounds and calls DAQP (a dual active-set solver for small dense QPs) warm-started from
the previous active set, through its set-up-once `daqp.Model`.

With `count_active` set, each solve also counts which constraints hold with equality
at its solution (`ACTIVE`, `active_ticks`): a family is active at a tick when any of its
rows over the horizon lies on its bound, read from the solution and the bounds
(solver-independent); `first` counts the ticks at which its first row (u_0, or the
state x_1 after it) is. Off by default: it costs about half a QP solve a tick.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from time import perf_counter_ns

import numpy as np

try:
    import daqp
except ImportError:  # pragma: no cover - daqp is a dependency; kept for a clear message
    daqp = None


@dataclass(frozen=True)
class Limits:
    pos: tuple[float, float] = (0.0, 2.6)  # mm
    vel: tuple[float, float] = (-100.0, 100.0)  # mm/s
    u: tuple[float, float] = (-10.0, 10.0)  # A


def prediction_matrices(A: np.ndarray, B: np.ndarray, N: int):
    """Phi[i] = A^(i+1), Gamma[i, j] = A^(i-j) B for j <= i: x_{i+1} = Phi[i] x0 + sum_j Gamma[i,j] u_j."""
    n = A.shape[0]
    phi = np.zeros((N, n, n))
    gamma = np.zeros((N, N, n))
    power = np.eye(n)
    powers = []
    for i in range(N):
        powers.append(power)
        power = A @ power
        phi[i] = power
    for i in range(N):
        for j in range(i + 1):
            gamma[i, j] = (powers[i - j] @ B).ravel()
    return phi, gamma


# The constraint families, in the order of `CondensedMPC.Ac`'s row blocks after the input box.
ACTIVE = ("current_max", "current_min", "position_max", "position_min", "velocity_max",
          "velocity_min")


class CondensedMPC:
    """The QP of one MPC; `solve(x0, r, w_pos, w_vel)` returns (u_0, status)."""

    def __init__(self, A: np.ndarray, B: np.ndarray, N: int = 15, limits: Limits = Limits(),
                 eps: float = 1e-6, penalty: float = 1e4, solver: str = "daqp",
                 lead_s: float = 0.0):
        A = np.asarray(A, float)
        B = np.asarray(B, float).reshape(-1, 1)
        self.A, self.B, self.N, self.limits, self.eps, self.penalty = A, B, N, limits, eps, penalty
        phi, gamma = prediction_matrices(A, B, N)
        # Rows of predicted position / velocity at i = 1..N.
        self.phi_p, self.phi_v = phi[:, 0, :], phi[:, 1, :]  # (N, 2)
        self.gam_p, self.gam_v = gamma[:, :, 0], gamma[:, :, 1]  # (N, N)
        nz = 3 * N
        H = np.zeros((nz, nz))
        H[:N, :N] = 2.0 * (self.gam_p.T @ self.gam_p + eps * np.eye(N))
        # A tiny curvature on the slacks keeps H positive definite for the dual solver;
        # the exact-penalty property comes from the linear term `penalty`.
        H[N:, N:] = 2.0 * eps * np.eye(2 * N)
        self.H = H
        self.f = np.zeros(nz)
        self.f[N:] = penalty
        # General rows: [Gp, -I, 0] z <= pos_hi - off_p ; [Gp, +I, 0] z >= pos_lo - off_p (and velocity).
        I, Z = np.eye(N), np.zeros((N, N))
        # The lower position bound holds for the position `lead_s` ahead at the predicted
        # speed, y + lead_s v: a braking distance, so the piston does not coast through it.
        self.lead = lead_s
        self.Ac = np.block([[self.gam_p, -I, Z], [self.gam_p + lead_s * self.gam_v, I, Z],
                            [self.gam_v, Z, -I], [self.gam_v, Z, I]])
        # The state rows' bounds are limits less an affine function of [x0; d] (d: an input
        # disturbance over the horizon): one matrix product a tick, `_M @ [x0; d]`.
        n = A.shape[0]
        self._n = n
        pos, vel = np.hstack([self.phi_p, self.gam_p]), np.hstack([self.phi_v, self.gam_v])
        self._M = np.vstack([pos, pos + lead_s * vel, vel, vel])
        self._xd = np.zeros(n + N)
        # [x0; d] as the caller of `solve_xd` fills it in place: x0, then d_0..d_{N-1}
        self.xd_x, self.xd_d = self._xd[:n], self._xd[n:]
        self._off = np.zeros(4 * N)
        self._m2gT = -2.0 * self.gam_p.T  # f[:N] = -2 Gp^T (r - off_p); the 2 is exact
        self._res = np.zeros(N)
        # Simple bounds first (DAQP convention: the first nz entries of the bounds); the
        # state rows' 4N bounds are written by each assembly (`_assemble`, from `limits`).
        self.bu = np.concatenate([np.full(N, limits.u[1]), np.full(2 * N, 1e30), np.zeros(4 * N)])
        self.bl = np.concatenate([np.full(N, limits.u[0]), np.zeros(2 * N), np.zeros(4 * N)])
        # The slices a tick writes, made once (a view costs as much as a small ufunc call).
        self._views = (self._off[:N], self.f[:N], self.bu[3 * N:], self.bl[3 * N:])
        self.solver = solver
        self.failures = 0
        self.solve_ns: list[int] = []
        self.last_u = np.zeros(N)
        self.count_active = False
        self._active = np.zeros((len(ACTIVE), 2), dtype=np.int64)
        # The gap to each bound as one product: [I; -I; +-Ac] z less the bounds, >= -tol
        # where active; each state row has one finite side (upper for +1, lower for -1).
        sign = np.concatenate([np.ones(N), -np.ones(N), np.ones(N), -np.ones(N)])
        eye_u = np.hstack([np.eye(N), np.zeros((N, 2 * N))])
        self._gap_m = np.vstack([eye_u, -eye_u, sign[:, None] * self.Ac])
        self._upper_row = sign > 0
        self._gap = np.zeros(6 * N)
        self._bound = np.zeros(6 * N)
        self._setup = False
        if solver == "daqp":
            if daqp is None:
                raise ImportError("the MPC needs the 'daqp' package (pip install daqp)")
            self.model = daqp.Model()
        elif solver != "osqp":
            raise ValueError(f"unknown QP solver '{solver}' (daqp or osqp)")

    @property
    def limits(self) -> Limits:
        return self._limits

    @limits.setter
    def limits(self, lim: Limits) -> None:
        """The box; the state rows' bound vectors follow (a new floor sets a new box)."""
        N, inf = self.N, 1e30
        self._limits = lim
        self._hi = np.concatenate([np.full(N, lim.pos[1]), np.full(N, inf), np.full(N, lim.vel[1]),
                                   np.full(N, inf)])
        self._lo = np.concatenate([np.full(N, -inf), np.full(N, lim.pos[0]), np.full(N, -inf),
                                   np.full(N, lim.vel[0])])

    def qp(self, x0, r, w_pos=None, w_vel=None):
        """(H, f, A, bl, bu) of the QP for this tick (also for checking against other solvers).

        r: reference r_{k+1..k+N} [mm]; w_pos/w_vel: the predicted effect of the
        disturbance on position/velocity (and the output offset C_d d for position).
        Only the linear term and the bounds of the state rows change from tick to tick."""
        N = self.N
        off = self._M[:, :self._n] @ np.asarray(x0, float)
        if w_pos is not None:
            off[:N] += w_pos
            off[N:2 * N] += w_pos
        if w_vel is not None:
            off[N:2 * N] += self.lead * np.asarray(w_vel)
            off[2 * N:3 * N] += w_vel
            off[3 * N:] += w_vel
        return self._assemble(off, r)

    def qp_d(self, x0, r, d):
        """`qp` for an input disturbance d_0..d_{N-1} (w = Gamma d), in one product."""
        self.xd_x[:] = x0
        self.xd_d[:] = d
        return self._assemble_xd(r)

    def _assemble_xd(self, r) -> tuple:
        """The QP of [x0; d] as it stands in `xd_x`, `xd_d`."""
        off = self._off
        off_p, f_u, bu_s, bl_s = self._views
        np.dot(self._M, self._xd, out=off)
        np.subtract(r, off_p, out=self._res)
        np.dot(self._m2gT, self._res, out=f_u)
        np.subtract(self._hi, off, out=bu_s)
        np.subtract(self._lo, off, out=bl_s)
        return self.H, self.f, self.Ac, self.bl, self.bu

    def _assemble(self, off: np.ndarray, r) -> tuple:
        g = 3 * self.N
        np.subtract(r, off[:self.N], out=self._res)
        np.dot(self._m2gT, self._res, out=self.f[:self.N])
        np.subtract(self._hi, off, out=self.bu[g:])
        np.subtract(self._lo, off, out=self.bl[g:])
        return self.H, self.f, self.Ac, self.bl, self.bu

    def solve(self, x0, r, w_pos=None, w_vel=None) -> tuple[float, int]:
        """First input of the optimal sequence and a status (1 = optimal)."""
        t0 = perf_counter_ns()
        return self._solve(t0, *self.qp(x0, r, w_pos, w_vel))

    def solve_d(self, x0, r, d) -> tuple[float, int]:
        """`solve` with an input disturbance over the horizon (`qp_d`)."""
        t0 = perf_counter_ns()
        return self._solve(t0, *self.qp_d(x0, r, d))

    def solve_xd(self, r) -> tuple[float, int]:
        """`solve_d` with x0 and d written in place into `xd_x` and `xd_d` (no copies)."""
        t0 = perf_counter_ns()
        return self._solve(t0, *self._assemble_xd(r))

    def _solve(self, t0: int, H, f, A, bl, bu) -> tuple[float, int]:
        """Solve the assembled QP; `t0` (ns) began the assembly: `solve_ns` holds what a
        solve costs, assembly and solver (what benchmarks/controller_tick.py times)."""
        if self.solver == "daqp":
            if not self._setup:
                self.model.setup(H, f, A, bu, bl, np.zeros(len(bu), dtype=np.int32))
                self._setup = True
            else:
                self.model.update(f=f, bupper=bu, blower=bl)
            z, _, status, _ = self.model.solve()
            ok = status >= 1
        else:
            z, ok = self._solve_osqp(H, f, A, bl, bu)
            status = 1 if ok else -1
        self.solve_ns.append(perf_counter_ns() - t0)
        # z . z is finite exactly when every entry is: the bounds keep |z| <= 1e30, far
        # below the 1e154 at which a square overflows (one BLAS call, not a reduction)
        if not ok or not math.isfinite(z.dot(z)):
            self.failures += 1
            status = min(int(status), -1)
            # Fall back to the rest of the last good plan (shifted), which respects the
            # input box; at worst zero current.
            self.last_u = np.append(self.last_u[1:], 0.0)
            return float(np.clip(self.last_u[0], *self.limits.u)), int(status)
        self.last_u[:] = z[: self.N]
        if self.count_active:
            self._count_active(z)
        return float(z[0]), int(status)

    def _count_active(self, z: np.ndarray, tol: float = 1e-6) -> None:
        """Add this solution's active constraint families to the counts. `tol` (in the
        rows' units, mm, mm/s, A) is far above the solvers' 1e-8..1e-12 residuals and far
        below any margin the plan keeps on purpose."""
        N, g = self.N, 3 * self.N
        b = self._bound
        b[:N], b[N:2 * N] = self.limits.u[1], -self.limits.u[0]
        np.copyto(b[2 * N:], np.where(self._upper_row, self.bu[g:], np.negative(self.bl[g:])))
        np.dot(self._gap_m, z, out=self._gap)
        hit = (self._gap >= b - tol).reshape(6, N)
        self._active[:, 0] += hit.any(axis=1)
        self._active[:, 1] += hit[:, 0]  # u_0, or the state x_1 after it

    def active_ticks(self) -> dict:
        """Per constraint family (counted with `count_active` set), the successful solves
        at which it was active somewhere
        over the horizon (`horizon`) and at the first step (`first`: the applied u_0, or
        the predicted state x_1 it leads to)."""
        out = {name: {"horizon": int(n[0]), "first": int(n[1])}
               for name, n in zip(ACTIVE, self._active)}
        return out | {"solves": len(self.solve_ns) - self.failures}

    def timing_us(self) -> dict[str, float]:
        """p50 and p99 of the solves (QP assembly, solver update and solve) [us]."""
        if not self.solve_ns:
            return {}
        us = np.asarray(self.solve_ns, float) / 1e3
        return {"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)),
                "n": len(us)}

    def _solve_osqp(self, H, f, A, bl, bu):
        import osqp
        import scipy.sparse as sp

        N = 3 * self.N
        Afull = sp.vstack([sp.eye(N), sp.csc_matrix(A)], format="csc")
        if not hasattr(self, "_osqp"):
            self._osqp = osqp.OSQP()
            self._osqp.setup(sp.csc_matrix(np.triu(H)), f, Afull, bl, bu, verbose=False,
                             eps_abs=1e-8, eps_rel=1e-8, polishing=True, warm_starting=True)
        else:
            self._osqp.update(q=f, l=bl, u=bu)
        res = self._osqp.solve()
        return res.x, res.info.status_val in (1, 2)
