"""The per-tick fast paths give what the plain computation gives: the recorder's held
dataset extents, the tabulated wrapped reference preview and its deviation tables, the
MPC's in-place [x0; d], the disturbance memory's kept indices, the master's block noise."""
from __future__ import annotations

import numpy as np
import pytest

from icpwb.control.mpc import CondensedMPC, Limits
from icpwb.control.observer import DisturbanceMemory
from icpwb.control.reference import PulseShape
from icpwb.control.tracking import PulseReference
from icpwb.cosim.results.recorder import OutputError, Recorder, open_run
from icpwb.cosim.step.master import _Noise


def test_held_extents_append_where_hdf5_says_the_data_ends(tmp_path):
    """Full blocks (one chunk each), a partial block, one-row table appends and a refused
    integer row: every dataset ends up with exactly the rows written, in order."""
    rec = Recorder(tmp_path / "run.h5", {})
    traces = rec.stream("traces", [("time", "s"), ("x", "1"), ("n", "1", "i4")], block_rows=64)
    table = rec.table("beats", [("k", "1", "i8"), ("v", "mm")])
    rec.start()
    for k in range(64 * 3 + 5):  # three full blocks, then five rows
        traces.row()[:] = (k * 1e-3, k * 0.5, k)
        if traces.commit():
            traces.write()
    for k in range(7):
        table.append([k, k / 4])
    with pytest.raises(OutputError, match="cannot be recorded exactly"):
        table.extend([[2.0**60, 1.0]])  # refused before anything is written
    table.append([7, 7 / 4])
    rec.close("complete")
    with open_run(tmp_path / "run.h5") as f:
        n = 64 * 3 + 5
        np.testing.assert_array_equal(f["traces/time"][:], np.arange(n) * 1e-3)
        np.testing.assert_array_equal(f["traces/x"][:], np.arange(n) * 0.5)
        assert f["traces/n"][:].tolist() == list(range(n)) and f["traces/n"].dtype == np.int32
        assert f["beats/k"][:].tolist() == list(range(8))
        np.testing.assert_array_equal(f["beats/v"][:], np.arange(8) / 4)


@pytest.mark.parametrize("stretch", [1.0, 0.8])
def test_wrapped_preview_is_the_pulse_at_the_wrapped_times(stretch):
    """Where the horizon passes one RR interval after the trigger, the preview is the pulse
    at (t - RR) there and at t before, divided by the stretch: computed here directly, for
    every phase up to far past a missed trigger, across two RR estimates and two shapes."""
    dt, N = 0.01, 15
    for shape in (PulseShape(), PulseShape(delay_s=0.03, magnitude_mm=1.7, neg_magnitude_mm=0.2)):
        ref = PulseReference(shape, dt, N)
        ref.stretch = stretch
        for rr in (0.66, 0.81):
            ref.qrs = type("RR", (), {"rr_s": rr})()
            for phase in [*range(0, 100), 250, 1000]:
                t = (phase + np.arange(1, N + 1)) * dt
                if t[-1] < rr:
                    continue
                want = shape.position(np.where(t >= rr, t - rr, t) / stretch)
                got = ref.preview(phase)
                assert got.tobytes() == want.tobytes(), (shape, rr, phase)


def test_preview_less_is_the_preview_less_the_offset():
    """The deviation tables give preview(phase) - offset bit for bit: before a trigger,
    inside the pulse, past it, across the wrap and far past a missed trigger; for two
    shapes, two RR estimates (and none) and two offsets; and they cannot be written."""
    dt, N = 0.01, 15
    for shape in (PulseShape(), PulseShape(delay_s=0.03, magnitude_mm=1.7, neg_magnitude_mm=0.2)):
        ref = PulseReference(shape, dt, N)
        for rr in (None, 0.66, 0.81):
            ref.qrs = type("RR", (), {"rr_s": rr})()
            for offset in (0.63, 0.1 + 0.2):
                for phase in [-1, *range(0, 120), 250, 1000]:
                    want = np.subtract(ref.preview(phase), offset)
                    got = ref.preview_less(phase, offset)
                    assert got.tobytes() == want.tobytes(), (shape, rr, offset, phase)
                    assert not got.flags.writeable


def test_solve_xd_is_solve_d():
    """The QP of [x0; d] written in place solves as solve_d's copy of the same numbers:
    the same u_0, status and plan on a random closed loop with active limits."""
    A = np.array([[1.0, 0.0098], [0.0, 0.96]])
    B = np.array([0.0011, 0.21])
    lim = Limits(pos=(0.0, 1.6), vel=(-40.0, 40.0), u=(-3.0, 3.0))
    a, b = CondensedMPC(A, B, 15, lim, lead_s=0.006), CondensedMPC(A, B, 15, lim, lead_s=0.006)
    rng = np.random.default_rng(3)
    x = np.array([0.5, 0.0])
    for k in range(300):
        r = 0.8 + 0.9 * np.sin(0.05 * (k + np.arange(1, 16)))
        d = 0.3 * rng.standard_normal(15)
        ua, sa = a.solve_d(x, r, d)
        b.xd_x[:] = x
        b.xd_d[:] = d
        ub, sb = b.solve_xd(r)
        assert (ua, sa) == (ub, sb) and a.last_u.tobytes() == b.last_u.tobytes(), k
        x = A @ x + B * (ua + d[0])
    assert a.failures == b.failures < 30  # the fallback path, when taken, is taken by both


def test_memory_prediction_wraps_and_holds_as_the_formula_says():
    """predict reads prev[min((phase + i) mod period, stored - 1)] once the horizon wraps
    or runs past the stored beat; the kept index rows follow a new period and length."""
    mem = DisturbanceMemory(capacity=300)
    out, N = np.zeros(15), 15
    for length, period in ((67, 67), (60, 66), (70, 64), (70, None)):
        for j in range(length):
            mem.record(j, np.sin(0.1 * j) + 0.01 * length)
        mem.new_period()
        for phase in range(0, 90):
            mem.predict(phase, N, period, out, fallback=-1.0)
            i = phase + np.arange(N)
            if period:
                i = i % period
            want = mem.prev[np.minimum(i, mem.prev_len - 1)]
            assert out.tobytes() == want.tobytes(), (length, period, phase)


def test_block_noise_is_each_ticks_own_draw():
    """The master's noise blocks hold, row after row, what a draw of one tick's values
    scaled by the standard deviations gives, across block refills."""
    std = np.array([0.002, 0.0, 0.02])
    noise = _Noise(np.random.default_rng(11), std, ticks=5000)
    plain = np.random.default_rng(11)
    for k in range(2500):
        want = plain.standard_normal(3) * std
        assert noise.next().tobytes() == want.tobytes(), k
