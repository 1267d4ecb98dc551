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
"""
from __future__ import annotations

from dataclasses import dataclass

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


class QPFailure(RuntimeError):
    pass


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
        # Simple bounds first (DAQP convention: the first nz entries of the bounds).
        self.bu = np.concatenate([np.full(N, limits.u[1]), np.full(2 * N, 1e30), np.zeros(4 * N)])
        self.bl = np.concatenate([np.full(N, limits.u[0]), np.zeros(2 * N), np.zeros(4 * N)])
        # Rows [Gp,-I] and [Gv,-I] carry only an upper bound, [Gp,+I] and [Gv,+I] only a lower.
        inf = 1e30
        g = 3 * N
        self.bl[g:g + N] = -inf
        self.bu[g + N:g + 2 * N] = inf
        self.bl[g + 2 * N:g + 3 * N] = -inf
        self.bu[g + 3 * N:] = inf
        self._g = np.zeros(N)
        self.solver = solver
        self.failures = 0
        self.last_u = np.zeros(N)
        self._setup = False
        if solver == "daqp":
            if daqp is None:
                raise ImportError("the MPC needs the 'daqp' package (pip install daqp)")
            self.model = daqp.Model()
        elif solver != "osqp":
            raise ValueError(f"unknown QP solver '{solver}' (daqp or osqp)")

    def qp(self, x0, r, w_pos=None, w_vel=None):
        """(H, f, A, bl, bu) of the QP for this tick (also for checking against other solvers).

        r: reference r_{k+1..k+N} [mm]; w_pos/w_vel: the predicted effect of the
        disturbance on position/velocity (and the output offset C_d d for position).
        Only the linear term and the bounds of the state rows change from tick to tick."""
        N, lim = self.N, self.limits
        x0 = np.asarray(x0, float)
        off_p = self.phi_p @ x0
        off_v = self.phi_v @ x0
        if w_pos is not None:
            off_p += w_pos
        if w_vel is not None:
            off_v += w_vel
        np.dot(self.gam_p.T, np.asarray(r, float) - off_p, out=self._g)
        np.multiply(self._g, -2.0, out=self.f[:N])
        g = 3 * N
        np.subtract(lim.pos[1], off_p, out=self.bu[g:g + N])
        np.subtract(lim.pos[0], off_p + self.lead * off_v, out=self.bl[g + N:g + 2 * N])
        np.subtract(lim.vel[1], off_v, out=self.bu[g + 2 * N:g + 3 * N])
        np.subtract(lim.vel[0], off_v, out=self.bl[g + 3 * N:])
        return self.H, self.f, self.Ac, self.bl, self.bu

    def solve(self, x0, r, w_pos=None, w_vel=None) -> tuple[float, int]:
        """First input of the optimal sequence and a status (1 = optimal)."""
        H, f, A, bl, bu = self.qp(x0, r, w_pos, w_vel)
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
        if not ok or not np.all(np.isfinite(z)):
            self.failures += 1
            status = min(int(status), -1)
            # Fall back to the rest of the last good plan (shifted), which respects the
            # input box; at worst zero current.
            self.last_u = np.append(self.last_u[1:], 0.0)
            return float(np.clip(self.last_u[0], *self.limits.u)), int(status)
        self.last_u = z[: self.N].copy()
        return float(z[0]), int(status)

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
