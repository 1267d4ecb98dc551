"""MPC QP, disturbance observer, periodic memory and PID on the linear model."""
from __future__ import annotations

import numpy as np
import pytest
import quadprog
from scipy.linalg import expm

from icpwb.control.mpc import CondensedMPC, Limits
from icpwb.control.observer import DisturbanceMemory, DisturbanceModel, NotDetectable, Observer, detectability
from icpwb.control.pid import PID, damped_integrator, simc_tuning

DT = 0.01


def model(a=60.0, b=15000.0, leak=0.0):
    """ZOH of x'' = -a x' + b u (optionally with a slight position leak, i.e. no exact integrator)."""
    Ac = np.array([[-leak, 1.0], [0.0, -a]])
    Bc = np.array([[0.0], [b]])
    M = expm(np.block([[Ac, Bc], [np.zeros((1, 3))]]) * DT)
    return M[:2, :2], M[:2, 2:].ravel()


def reference_solve(H, f, A, bl, bu):
    """The same QP solved by quadprog (Goldfarb-Idnani dual method, exact active set)."""
    n = H.shape[0]
    G = np.vstack([np.eye(n), A])
    rows, rhs = [], []
    for g, lo, hi in zip(G, np.asarray(bl), np.asarray(bu)):
        if hi < 1e20:
            rows.append(-g)
            rhs.append(-hi)
        if lo > -1e20:
            rows.append(g)
            rhs.append(lo)
    return quadprog.solve_qp(H, -f, np.array(rows).T, np.array(rhs))[0]


def test_qp_matches_a_high_accuracy_solver_on_random_instances():
    A, B = model()
    mpc = CondensedMPC(A, B, 15)
    rng = np.random.default_rng(0)
    worst = 0.0
    active = 0
    for _ in range(60):
        x0 = np.array([rng.uniform(0.2, 2.4), rng.uniform(-60, 60)])
        r = np.clip(rng.uniform(0.3, 3.2) + rng.normal(0, 0.4, 15).cumsum() * 0.1, -0.5, 3.5)
        w_pos = rng.normal(0, 0.05, 15)
        w_vel = rng.normal(0, 2.0, 15)
        u0, status = mpc.solve(x0, r, w_pos, w_vel)
        assert status >= 1
        ours = mpc.last_u.copy()
        H, f, Ac, bl, bu = mpc.qp(x0, r, w_pos, w_vel)
        ref = reference_solve(H, f, Ac, bl, bu)
        worst = max(worst, np.max(np.abs(ours - ref[:15])))
        active += int(np.any(np.abs(ours) > 9.999) or np.any(r > 2.6))
    assert worst < 1e-4  # A, over the whole input sequence
    assert active > 10  # the sample exercised input saturation and state limits


def test_soft_limits_hold_when_feasible_and_keep_the_qp_solvable_when_not():
    A, B = model()
    lim = Limits()
    mpc = CondensedMPC(A, B, 15, lim)
    u, status = mpc.solve(np.array([2.0, 0.0]), np.full(15, 3.5))  # reference beyond the limit
    assert status >= 1
    x = np.array([2.0, 0.0])
    for ui in mpc.last_u:
        x = A @ x + B * ui
        assert x[0] <= lim.pos[1] + 1e-6  # the soft bound is met exactly: the penalty is exact
    # Start outside the velocity limit: the hard problem is infeasible, the soft one is not.
    u, status = mpc.solve(np.array([1.0, 400.0]), np.full(15, 1.0))
    assert status >= 1 and -10.0 <= u <= 10.0


def test_solver_failure_falls_back_to_a_safe_input_and_is_counted():
    A, B = model()
    mpc = CondensedMPC(A, B, 15)
    mpc.solve(np.array([1.0, 0.0]), np.full(15, 1.2))
    plan = mpc.last_u.copy()
    u, status = mpc.solve(np.array([np.nan, 0.0]), np.full(15, 1.2))
    assert mpc.failures == 1 and status < 1
    assert u == pytest.approx(plan[1]) and abs(u) <= 10.0


def test_output_disturbance_is_not_detectable_with_an_exact_integrator():
    A, B = model()
    C = np.array([1.0, 0.0])
    assert detectability(A, C, DisturbanceModel.of("output", B)) < 1e-9
    with pytest.raises(NotDetectable, match="output disturbance is not detectable"):
        Observer(A, B, C, DisturbanceModel.of("output", B))
    assert detectability(A, C, DisturbanceModel.of("input", B)) > 1e-3
    A2, B2 = model(leak=0.5)  # no exact integrator: the paper's choice becomes detectable
    assert detectability(A2, C, DisturbanceModel.of("output", B2)) > 1e-4


@pytest.mark.parametrize("kind", ["input", "output"])
def test_observer_converges_on_a_constant_disturbance(kind):
    leak = 0.5 if kind == "output" else 0.0
    A, B = model(leak=leak)
    C = np.array([1.0, 0.0])
    obs = Observer(A, B, C, DisturbanceModel.of(kind, B), poles=(0.6, 0.65, 0.7))
    d_true = 0.3 if kind == "input" else 0.05  # A or mm
    x = np.array([1.0, 0.0])
    obs.reset(np.array([0.9, 0.0]))
    for k in range(300):
        u = 0.2 * np.sin(0.1 * k)
        y = C @ x + (d_true if kind == "output" else 0.0)
        obs.update(u, y)
        x = A @ x + B * (u + (d_true if kind == "input" else 0.0))
    assert obs.d == pytest.approx(d_true, abs=1e-6)
    assert np.allclose(obs.x, x, atol=1e-5)


def test_periodic_memory_learns_a_periodic_disturbance_and_beats_plain_offset_free():
    """Closed loop on the linear model with a load pulse that repeats every beat (100 ticks).

    The memory holds the observer's estimate, i.e. a low-passed and delayed copy of the
    load; with fast observer poles and the lag compensated it anticipates most of it."""
    A, B = model()
    C = np.array([1.0, 0.0])
    T = 100
    phase = np.arange(T)
    d_beat = 0.3 * np.exp(-0.5 * ((phase - 30) / 6.0) ** 2)  # A, a pulse of load each beat
    r_beat = 0.63 + 0.5 * np.clip(1 - np.abs(phase - 30) / 15.0, 0, None)

    def run(periodic: bool, lag: int = 3):
        mpc = CondensedMPC(A, B, 15)
        obs = Observer(A, B, C, DisturbanceModel.of("input", B), poles=(0.1, 0.15, 0.2))
        mem = DisturbanceMemory(capacity=T + 20)
        obs.reset(np.array([0.63, 0.0]))
        x = np.array([0.63, 0.0])
        dvec = np.zeros(15)
        conv, err = [], []
        for beat in range(12):
            if beat:
                conv.append(mem.new_period())
            for p in range(T):
                if periodic:
                    mem.predict(p, 15, T, dvec, obs.d)
                else:
                    dvec[:] = obs.d
                r = r_beat[(p + np.arange(1, 16)) % T]
                u, _ = mpc.solve(obs.x, r, mpc.gam_p @ dvec, mpc.gam_v @ dvec)
                y = C @ x
                obs.update(u, y)
                mem.record(p - lag, obs.d)
                err.append(r_beat[p] - y)
                x = A @ x + B * (u + d_beat[p])
        return np.array(conv), np.sqrt(np.mean(np.square(err[-3 * T:])))

    conv, rms_memory = run(True)
    _, rms_plain = run(False)
    # No memory to compare with at the first trigger; then the estimate repeats (in this
    # linear, noise-free loop the observer error does not depend on the input at all).
    assert np.isinf(conv[0]) and np.all(conv[1:] < 1e-9)
    assert rms_memory < 0.75 * rms_plain  # and uses it: the repeated load is anticipated


def test_pid_tuned_by_simc_is_stable_and_calm():
    A, B = model()
    a, b = damped_integrator(A, B, DT)
    assert a == pytest.approx(60.0, rel=1e-9) and b == pytest.approx(15000.0, rel=1e-9)
    pid = PID(simc_tuning(a, b, DT, tau_c=0.1), DT)
    x = np.array([0.63, 0.0])
    ys = []
    for k in range(300):
        u = pid.step(1.13, x[0])
        x = A @ x + B * u
        ys.append(x[0])
    ys = np.array(ys)
    assert abs(ys[-1] - 1.13) < 1e-3  # integral action: no offset
    assert ys.max() < 1.13 + 0.25 * 0.5  # overshoot below 25 % of the step
    t63 = np.argmax(ys > 0.63 + 0.63 * 0.5) * DT
    assert 0.05 < t63 < 0.4  # conservative: about tau_c, not aggressive


def _families_active(A, B, x0, z, w_pos, w_vel, lim: Limits, N: int, tol: float = 1e-5):
    """Which constraint families hold with equality at the solution z, by simulating the
    model with z's inputs (not through the MPC's condensed matrices): per family
    (any over the horizon, at the first step)."""
    u, s_pos, s_vel = z[:N], z[N:2 * N], z[2 * N:3 * N]
    x, pos, vel = np.array(x0, float), np.zeros(N), np.zeros(N)
    for i in range(N):
        x = A @ x + B * u[i]
        pos[i], vel[i] = x[0] + w_pos[i], x[1] + w_vel[i]
    hits = (u >= lim.u[1] - tol, u <= lim.u[0] + tol,
            pos - s_pos >= lim.pos[1] - tol, pos + s_pos <= lim.pos[0] + tol,
            vel - s_vel >= lim.vel[1] - tol, vel + s_vel <= lim.vel[0] + tol)
    return np.array([[h.any(), h[0]] for h in hits], dtype=int)


def test_active_set_counts_match_a_simulation_of_the_solution():
    A, B = model()
    N = 15
    lim = Limits(pos=(0.0, 2.6), vel=(-40.0, 40.0), u=(-0.3, 0.3))  # u: up to 75 mm/s
    mpc = CondensedMPC(A, B, N, lim)
    mpc.count_active = True
    rng = np.random.default_rng(3)
    expected = np.zeros((6, 2), dtype=int)
    for _ in range(80):
        x0 = np.array([rng.uniform(0.2, 2.4), rng.uniform(-30, 30)])
        r = np.clip(rng.uniform(0.3, 3.2) + rng.normal(0, 0.4, N).cumsum() * 0.1, -0.5, 3.5)
        w_pos, w_vel = rng.normal(0, 0.05, N), rng.normal(0, 2.0, N)
        _, status = mpc.solve(x0, r, w_pos, w_vel)
        assert status >= 1
        ref = reference_solve(*mpc.qp(x0, r, w_pos, w_vel))
        expected += _families_active(A, B, x0, ref, w_pos, w_vel, lim, N)
    got = mpc.active_ticks()
    assert got["solves"] == 80
    for k, name in enumerate(("current_max", "current_min", "position_max", "position_min",
                              "velocity_max", "velocity_min")):
        assert (got[name]["horizon"], got[name]["first"]) == tuple(expected[k]), name
    # the sample is one where the limits bind: inputs, positions and velocities
    assert min(expected[0, 0], expected[2, 0], expected[4, 0] + expected[5, 0]) > 5
    assert all(got[n]["first"] <= got[n]["horizon"] for n in got if n != "solves")


def test_no_active_constraint_inside_a_loose_box():
    A, B = model()
    mpc = CondensedMPC(A, B, 15, Limits(pos=(-100.0, 100.0), vel=(-1e4, 1e4), u=(-1e3, 1e3)))
    mpc.count_active = True
    mpc.solve(np.array([0.63, 0.0]), np.full(15, 0.7))
    counts = mpc.active_ticks()
    assert counts["solves"] == 1
    assert all(counts[n] == {"horizon": 0, "first": 0} for n in counts if n != "solves")
