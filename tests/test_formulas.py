"""The formulas the workbench's figures rest on, against values computed by hand (written
out in the comments) or by an independent reference (scipy, the paper's equations).

Pure and fast (no FMU is built): these are the tests the mutation run uses
(docs/mutation.md). Covered: NRMSE, MATE and their alignment at the controller ticks
(icpwb.cosim.results.metrics, icpwb.control.metrics), amplification, mean rise and the
learning cost J (icpwb.learning.cost), the pulse reference (icpwb.control.reference),
unit factors and offsets (icpwb.models_fmu.units, icpwb.cosim.fmi.units). The QRS
detector's thresholds are in tests/test_qrs_thresholds.py, the unit conversion on every
path of a run in tests/test_unit_paths.py.
"""
from __future__ import annotations

import json
import math
import re
import textwrap

import h5py
import numpy as np
import pytest

from icpwb.control.metrics import lowest_position, window_tracking
from icpwb.control.reference import PulseShape
from icpwb.cosim.fmi.units import (BY_NAME, ROLE_UNITS, UNCHECKED, Conversion, UnitDef, UnitMismatch,
                                   fmu_units, known, resolve)
from icpwb.cosim.results.metrics import (at_ticks, beat_table, count_outside, mate, nrmse_pct,
                                         percentiles_us, summarise, tracking_block)
from icpwb.learning.cost import amplification, cost, mean_rise_energy, mean_rise_pct
from icpwb.models_fmu.units import BaseUnit, UnitError, parse_unit

MMHG = 133.322387415  # Pa per mmHg (ISO 80000-4)


# ------------------------------------------------------------------ NRMSE and MATE
def test_nrmse_is_the_rms_error_in_percent_of_the_reference_range():
    r = np.array([0.0, 1.0, 2.0, 3.0, 4.0])  # range 4
    y = r + np.array([1.0, -1.0, 1.0, -1.0, 1.0])  # error +-1: RMS 1
    assert nrmse_pct(r, y) == pytest.approx(25.0, rel=1e-15)  # 100 * 1 / 4
    # errors 0, 0, 0, 0, 2: RMS sqrt(4/5); range 4
    assert nrmse_pct(r, r + [0, 0, 0, 0, 2.0]) == pytest.approx(100 * math.sqrt(0.8) / 4, rel=1e-15)
    # an explicit span replaces the range
    assert nrmse_pct(r, y, span=10.0) == pytest.approx(10.0, rel=1e-15)
    assert nrmse_pct(r, y, span=0.5) == pytest.approx(200.0, rel=1e-15)
    assert math.isnan(nrmse_pct(np.full(3, 2.0), np.zeros(3)))  # no range
    assert math.isnan(nrmse_pct(r, y, span=0.0))
    assert nrmse_pct(r, r) == 0.0


def test_mate_is_the_largest_absolute_error_of_either_sign():
    r = np.array([1.0, 2.0, 3.0])
    assert mate(r, r + [0.5, -2.0, 1.0]) == 2.0
    assert mate(r, r + [0.5, 2.0, -3.0]) == 3.0
    assert mate(r, r) == 0.0


def test_percentiles_and_outside_counts():
    s = np.arange(1.0, 101.0)  # 1..100: numpy's linear percentiles 50.5 and 99.01
    assert percentiles_us(s) == {"p50": 50.5, "p99": pytest.approx(99.01, rel=1e-12), "max": 100.0, "n": 100}
    assert percentiles_us(np.empty(0)) == {"p50": None, "p99": None, "max": None, "n": 0}
    x = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
    assert count_outside(x, -1.0, 1.0) == 2  # the limits themselves are inside
    assert count_outside(x, None, 0.5) == 2 and count_outside(x, -0.5, None) == 2
    assert count_outside(x, None, None) == 0


def test_at_ticks_takes_the_trace_row_at_each_tick():
    t_tr = np.arange(11) * 0.1  # rows at 0, 0.1, ... 1.0
    y = 10.0 * np.arange(11)
    t, r, out = at_ticks(np.array([0.0, 0.3, 0.7]), np.array([1.0, 2.0, 3.0, 4.0]), t_tr, y)
    np.testing.assert_array_equal(t, [0.0, 0.3, 0.7])
    np.testing.assert_array_equal(r, [1.0, 2.0, 3.0])  # one reference per tick
    np.testing.assert_array_equal(out, [0.0, 30.0, 70.0])
    # a tick past the trace's end is dropped; the trace's last row is still used
    t, r, out = at_ticks(np.array([0.9, 1.0, 1.1]), np.array([1.0, 2.0, 3.0]), t_tr, y)
    np.testing.assert_array_equal(out, [90.0, 100.0])
    np.testing.assert_array_equal(r, [1.0, 2.0])
    # more ticks than references: the extra ticks are dropped
    t, r, out = at_ticks(np.array([0.0, 0.1, 0.2]), np.array([5.0, 6.0]), t_tr, y)
    np.testing.assert_array_equal(t, [0.0, 0.1])


def _tracking_file(path, n_trace: int = 1001):
    """A run file's controller and traces groups: ticks every 10 ms (0 ... 0.99 s),
    traces every 1 ms; reference r_k = 1 + k/99 (range 1 mm), the true position at the
    ticks r_k + 0.1 (-1)^k, and 5 mm between the ticks (never read)."""
    t_ctl = np.arange(100) * 0.01
    r = 1.0 + np.arange(100) / 99.0
    t_tr = np.arange(n_trace) * 0.001
    y = np.full(n_trace, 5.0)
    k = np.arange(100)
    rows = 10 * k
    ok = rows < n_trace
    y[rows[ok]] = (r + 0.1 * (-1.0) ** k)[ok]
    f = h5py.File(path, "w")
    f["controller/time"], f["controller/reference_mm"] = t_ctl, r
    f["traces/time"], f["traces/Motor.position"] = t_tr, y
    f.attrs["roles"] = json.dumps({"position": "Motor.position"})
    f.attrs["references"] = json.dumps({"position": "reference_mm"})
    return f


def test_tracking_block_and_window_tracking_on_a_hand_made_run_file(tmp_path):
    with _tracking_file(tmp_path / "run.h5") as f:
        block = tracking_block(f, {"position": "Motor.position"}, {"position": "reference_mm"})
        # error +-0.1 at every tick, range 1: NRMSE 10 %, MATE 0.1
        assert block == {"nrmse_pct": pytest.approx(10.0, rel=1e-12), "mate_mm": pytest.approx(0.1, rel=1e-12),
                         "samples": 100, "channel": "Motor.position"}
        w = window_tracking(f, after_s=0.5)
        assert w["nrmse_pct"] == pytest.approx(10.0, rel=1e-12) and w["mate_mm"] == pytest.approx(0.1, rel=1e-12)
        assert w["after_s"] == 0.5
        assert lowest_position(f, after_s=0.0) == pytest.approx(1 + 1 / 99 - 0.1, rel=1e-12)  # r_1 - 0.1
        assert lowest_position(f, after_s=0.995) == 5.0  # only the row at 1.0 s
    # the window's RMS over its own ticks, normalised by the whole run's reference range:
    # ticks 50..99 carry errors 0.1 (-1)^k; the first half carries 0.3 instead
    with _tracking_file(tmp_path / "run2.h5") as f:
        y = f["traces/Motor.position"]
        r = f["controller/reference_mm"][:]
        for k in range(50):
            y[10 * k] = r[k] + 0.3
        late = window_tracking(f, after_s=0.5)
        assert late["nrmse_pct"] == pytest.approx(10.0, rel=1e-12)  # 100 * 0.1 / 1
        whole = window_tracking(f)
        assert whole["nrmse_pct"] == pytest.approx(100 * math.sqrt((50 * 0.09 + 50 * 0.01) / 100), rel=1e-12)
        assert whole["mate_mm"] == pytest.approx(0.3, rel=1e-12)
        # a window of a tenth of the run: range still the whole run's 1 mm (not 0.0909)
        assert window_tracking(f, after_s=0.9)["nrmse_pct"] == pytest.approx(10.0, rel=1e-12)
    with _tracking_file(tmp_path / "short.h5", n_trace=500) as f:  # traces end at 0.499 s
        block = tracking_block(f, {"position": "Motor.position"}, {"position": "reference_mm"})
        assert block["samples"] == 50
        # range of the 50 kept references: 49/99
        assert block["nrmse_pct"] == pytest.approx(100 * 0.1 / (49 / 99), rel=1e-12)
        assert tracking_block(f, {"position": "Motor.position"}, {"velocity": "reference_mm"}) == {}
    with _tracking_file(tmp_path / "two.h5", n_trace=11) as f:  # rows 0 ... 10 ms: two ticks
        block = tracking_block(f, {"position": "Motor.position"}, {"position": "reference_mm"})
        # r = 1, 1 + 1/99; y = 1.1, 1 + 1/99 - 0.1: errors 0.1, range 1/99
        assert block["samples"] == 2 and block["nrmse_pct"] == pytest.approx(100 * 0.1 * 99, rel=1e-12)
    with _tracking_file(tmp_path / "roles.h5") as f:
        # position first, whatever the order of the references (icp sorts before it)
        block = tracking_block(f, {"icp": "Motor.position", "position": "Motor.position"},
                               {"icp": "reference_mm", "position": "reference_mm"})
        assert block["channel"] == "Motor.position"
        f["traces/P.icp"] = f["traces/Motor.position"][:] + 1.0
        block = tracking_block(f, {"icp": "P.icp", "position": "Motor.position"},
                               {"icp": "reference_mm", "position": "reference_mm"})
        assert block["channel"] == "Motor.position" and block["mate_mm"] == pytest.approx(0.1, rel=1e-12)
        f["traces/M.v"] = f["traces/Motor.position"][:] + 2.0
        block = tracking_block(f, {"velocity": "M.v", "position": "Motor.position"},
                               {"velocity": "reference_mm", "position": "reference_mm"})
        assert block["channel"] == "Motor.position"  # also before a role that sorts after it
        block = tracking_block(f, {"icp": "P.icp"}, {"icp": "reference_mm"})  # no position: icp
        assert block["channel"] == "P.icp" and block["mate_mm"] == pytest.approx(1.1, rel=1e-12)
    with _tracking_file(tmp_path / "one.h5", n_trace=10) as f:  # one tick: no figure
        assert tracking_block(f, {"position": "Motor.position"}, {"position": "reference_mm"}) == {}


def test_beat_table_and_the_summary_icp_block(tmp_path):
    """R peaks at 0.25, 1.25, 2.25, 3.25 s (1 ms rows); ICP 10 + beat index + a square wave
    of +-0.5 within each beat: per beat mean 10 + k, peak-to-peak 1."""
    t = np.arange(4000) * 0.001
    ecg = np.zeros_like(t)
    for b in (250, 1250, 2250, 3250):
        ecg[b - 2:b + 3] = [0.2, 0.6, 1.0, 0.6, 0.2]
    k = np.floor(t - 0.25)
    icp = 10.0 + k + np.where((t - 0.25) % 1.0 < 0.5, 0.5, -0.5)
    with h5py.File(tmp_path / "beats.h5", "w") as f:
        f["traces/time"], f["traces/P.ecg"], f["traces/P.icp"] = t, ecg, icp
        f["traces/M.x"] = np.linspace(-1.0, 3.0, t.size)
        f["controller/time_us"] = np.array([3.0, 1.0, 2.0])
        roles = {"icp": "P.icp", "ecg": "P.ecg"}
        table = beat_table(f, roles)
        np.testing.assert_allclose(table["start_s"], [0.25, 1.25, 2.25], rtol=1e-12)
        np.testing.assert_allclose(table["mean"], [10.0, 11.0, 12.0], rtol=1e-12)
        np.testing.assert_allclose(table["p2p"], [1.0, 1.0, 1.0], rtol=1e-12)
        # a square wave of half-height 0.5: its fundamental has amplitude 4 * 0.5 / pi
        np.testing.assert_allclose(table["amp"], 2.0 / np.pi, rtol=2e-3)
        assert np.isnan(table["p2_p1"]).all()  # flat tops: no P1 or P2
        assert beat_table(f, {"icp": "P.icp"}) is None and beat_table(f, {"icp": "X", "ecg": "P.ecg"}) is None
        assert beat_table(f, {"ecg": "P.ecg"}) is None and beat_table(f, {"icp": "P.icp", "ecg": "X"}) is None

        class Lim:
            channel, min, max = "M.x", 0.0, 2.0
        out = summarise(f, roles, {"position": Lim()}, {}, wall_time_s=2.0)
        assert out["sim_time_s"] == pytest.approx(3.999, rel=1e-15)
        assert out["real_time_factor"] == pytest.approx(3.999 / 2.0, rel=1e-15)
        assert out["controller_timing_us"] == {"p50": 2.0, "p99": pytest.approx(2.98, rel=1e-12),
                                               "max": 3.0, "n": 3}
        # M.x from -1 to 3 in 3999 steps: below 0 for x < 0 (the first 1000 rows less one)
        below = int(np.count_nonzero(np.linspace(-1.0, 3.0, t.size) < 0.0))
        above = int(np.count_nonzero(np.linspace(-1.0, 3.0, t.size) > 2.0))
        assert out["constraint_violations"] == {"position": below + above, "velocity": None, "current": None}
        assert 990 < below < 1010 and 990 < above < 1010
        icp_block = out["icp"]
        assert icp_block["channel"] == "P.icp" and icp_block["beats"] == 3
        assert icp_block["beat_mean_mmHg"] == pytest.approx(11.0, rel=1e-12)
        assert icp_block["beat_p2p_mmHg"] == pytest.approx(1.0, rel=1e-12)
        assert icp_block["mean_mmHg"] == pytest.approx(icp.mean(), rel=1e-12)
        assert (icp_block["min_mmHg"], icp_block["max_mmHg"]) == (icp.min(), icp.max())
        assert out["tracking"] == {} and out["learning"] == {}
        assert summarise(f, roles, {}, {}, wall_time_s=0.0)["real_time_factor"] is None
        assert summarise(f, roles, {}, {}, wall_time_s=-1.0)["real_time_factor"] is None
        assert summarise(f, roles, {}, {}, wall_time_s=0.5)["real_time_factor"] == pytest.approx(7.998, rel=1e-15)
        # no ICP role, or one that was not recorded: no icp block
        assert summarise(f, {"ecg": "P.ecg"}, {}, {}, 1.0)["icp"] == {}
        assert summarise(f, {"icp": "X.icp"}, {}, {}, 1.0)["icp"] == {}
        # a limit on a channel that was not recorded: None, not a count
        class Gone:
            channel, min, max = "M.gone", 0.0, 1.0
        assert summarise(f, roles, {"current": Gone()}, {}, 1.0)["constraint_violations"]["current"] is None
    with h5py.File(tmp_path / "empty.h5", "w") as f:  # a run that wrote no row yet
        for name in ("time", "P.ecg", "P.icp"):
            f.create_dataset(f"traces/{name}", shape=(0,), maxshape=(None,), dtype=float)
        f.create_group("controller")
        out = summarise(f, {"icp": "P.icp", "ecg": "P.ecg"}, {}, {}, 1.0)
        assert out["icp"] == {} and out["sim_time_s"] == 0.0
        assert out["controller_timing_us"]["n"] == 0
    with h5py.File(tmp_path / "one_row.h5", "w") as f:  # one row: its value is the mean
        f["traces/time"], f["traces/P.icp"] = [0.0], [12.5]
        f.create_group("controller")
        icp = summarise(f, {"icp": "P.icp"}, {}, {}, 1.0)["icp"]
        assert (icp["mean_mmHg"], icp["min_mmHg"], icp["max_mmHg"]) == (12.5, 12.5, 12.5)


# ------------------------------------------------------------------ amplification, mean rise, J
def test_amplification_and_mean_rise():
    assert amplification(3.0, 1.5) == 2.0
    assert amplification(1.0, 4.0) == 0.25
    assert mean_rise_pct(16.5, 15.0) == pytest.approx(10.0, rel=1e-14)  # 1.5 / 15
    assert mean_rise_pct(14.25, 15.0) == pytest.approx(-5.0, rel=1e-14)
    assert mean_rise_pct(15.0, 15.0) == 0.0


def test_cost_is_the_papers_eq_bo_cost_with_lambda():
    """J = -(p_amp - p_amp_ref)^2 - lambda * E (paper eq. bo_cost), E in three readings."""
    p = np.array([15.0, 15.5, 16.0, 15.0])  # mean 15.375, peak-to-peak 1.0
    # deviations from the baseline mean 15: 0, 0.5, 1, 0: sum of squares 1.25
    for lam in (0.0, 0.5, 2.0):
        assert cost(p, 2.0, 15.0, lam, "sum") == pytest.approx(-1.0 - lam * 1.25, rel=1e-14)
        assert cost(p, 2.0, 15.0, lam, "mean") == pytest.approx(-1.0 - lam * 1.25 / 4, rel=1e-14)
        # the mean's shift: (15.375 - 15)^2 = 0.140625
        assert cost(p, 2.0, 15.0, lam, "mean_shift") == pytest.approx(-1.0 - lam * 0.140625, rel=1e-14)
    # the amplitude term alone: amp_ref 3.5 -> -(1 - 3.5)^2
    assert cost(p, 3.5, 15.0, 0.0) == -6.25
    # an amplitude above the reference costs as much as the same distance below it
    assert cost(p, 0.0, 15.375, 1.0, "mean_shift") == -1.0
    # deviations from another baseline: 16 -> -1, -0.5, 0, -1: sum 2.25, mean shift 0.390625
    assert cost(p, 1.0, 16.0, 1.0, "sum") == pytest.approx(-2.25, rel=1e-14)
    assert cost(p, 1.0, 16.0, 1.0, "mean_shift") == pytest.approx(-0.390625, rel=1e-14)
    assert cost([1.0, 3.0], 2.0, 2.0, 1.0, "sum") == -2.0  # a list works: E = 1 + 1
    with pytest.raises(ValueError, match="at least two ICP samples"):
        cost(np.array([15.0]), 2.0, 15.0)
    with pytest.raises(ValueError, match=r"energy must be one of sum, mean, mean_shift, mean_rise, got 'max'"):
        cost(p, 2.0, 15.0, 1.0, "max")
    for bad in ("zzz", "sun", "means"):  # sorting after or near the valid names
        with pytest.raises(ValueError, match="energy must be one of"):
            cost(p, 2.0, 15.0, 1.0, bad)
    # the defaults: lambda 0.1, energy mean_rise: rise 0.375 / 15 = 2.5 %, a0 = 1 -> E = 6.25
    assert cost(p, 2.0, 15.0) == pytest.approx(-1.0 - 0.1 * 6.25, rel=1e-14)


def test_mean_rise_reading_weighs_percent_of_mean_rise_against_amplification():
    """mean_rise: J / a0^2 = -(A - 2)^2 - lambda r^2 with r in % of the baseline mean."""
    p = np.array([15.0, 15.5, 16.0, 15.0])  # mean 15.375, peak-to-peak 1.0
    # baseline 15 mmHg, a0 = 0.8 (amp_ref 1.6): A = 1.25, r = 2.5 %
    for lam in (0.0, 0.3, 2.0):
        j = cost(p, 1.6, 15.0, lam, "mean_rise")
        assert j / 0.8 ** 2 == pytest.approx(-(1.25 - 2.0) ** 2 - lam * 2.5 ** 2, rel=1e-13)
    assert mean_rise_energy(15.375, 15.0, 1.6) == pytest.approx((0.8 * 2.5) ** 2, rel=1e-14)
    # the waveform scaled by 3 about the baseline: A stays 1.25 (a0 2.4), r triples to 7.5 %;
    # J / a0^2 reads the same formula, so lambda means the same at any amplitude
    q = 15.0 + 3.0 * (p - 15.0)  # mean 16.125, peak-to-peak 3.0
    assert cost(q, 4.8, 15.0, 1.0, "mean_rise") / 2.4 ** 2 == pytest.approx(
        -(1.25 - 2.0) ** 2 - 7.5 ** 2, rel=1e-13)
    # a mean below the baseline costs as much as the same rise above it
    assert mean_rise_energy(14.625, 15.0, 1.6) == mean_rise_energy(15.375, 15.0, 1.6)


# ------------------------------------------------------------------ the pulse reference
SHAPE = PulseShape(baseline_mm=0.5, delay_s=0.1, rise_s=0.2, up_s=0.1, fall_s=0.25,
                   magnitude_mm=2.0, neg_magnitude_mm=0.4, down_s=0.2)
# knots: t = 0, 0.1, 0.3, 0.4, 0.65, 0.75, 0.85; y = 0.5, 0.5, 2.5, 2.5, 0.5, 0.1, 0.5
HAND = [(-0.1, 0.5), (0.0, 0.5), (0.05, 0.5), (0.1, 0.5), (0.2, 1.5), (0.25, 2.0), (0.3, 2.5),
        (0.35, 2.5), (0.4, 2.5), (0.5, 2.5 - 2.0 * 0.1 / 0.25), (0.65, 0.5), (0.7, 0.3),
        (0.75, 0.1), (0.8, 0.3), (0.85, 0.5), (2.0, 0.5)]


def test_pulse_reference_at_hand_computed_points():
    for s, want in HAND:
        assert SHAPE.position(s) == pytest.approx(want, rel=1e-12, abs=1e-15), s
    ts = np.array([s for s, _ in HAND])
    np.testing.assert_allclose(SHAPE.position(ts), [w for _, w in HAND], rtol=1e-12, atol=1e-15)
    assert SHAPE.length_s == pytest.approx(0.85, rel=1e-15)
    assert SHAPE.peak_mm == 2.5 and SHAPE.trough_mm == pytest.approx(0.1, rel=1e-15)


def test_pulse_defaults_and_bounds():
    d = PulseShape()
    assert (d.baseline_mm, d.delay_s, d.rise_s, d.up_s, d.fall_s, d.magnitude_mm, d.neg_magnitude_mm,
            d.down_s) == (0.63, 0.06, 0.06, 0.04, 0.06, 1.0, 0.0, 0.05)
    assert d.length_s == pytest.approx(0.27, rel=1e-14)
    # no dip: the reference stays at the baseline after the fall
    assert d.position(0.25) == 0.63 and d.position(0.22 + 0.025) == pytest.approx(0.63, rel=1e-15)
    # zero delay, hold and dip are allowed
    z = PulseShape(delay_s=0.0, up_s=0.0, down_s=0.0, magnitude_mm=0.0)
    assert z.position(0.03) == 0.63 and z.length_s == pytest.approx(0.12, rel=1e-14)
    for name in ("delay_s", "rise_s", "up_s", "fall_s", "down_s", "magnitude_mm", "neg_magnitude_mm"):
        with pytest.raises(ValueError, match=f"pulse {name} must be >= 0, got -0.01"):
            PulseShape(**{name: -0.01})
        with pytest.raises(ValueError, match=f"pulse {name} must be >= 0, got nan"):
            PulseShape(**{name: float("nan")})
    for name in ("rise_s", "fall_s"):
        with pytest.raises(ValueError, match="rise_s and fall_s must be > 0"):
            PulseShape(**{name: 0.0})


# ------------------------------------------------------------------ Modelica unit strings
@pytest.mark.parametrize("text, factor, exps", [
    ("m", 1.0, {"m": 1}), ("km", 1e3, {"m": 1}), ("cm", 1e-2, {"m": 1}), ("um", 1e-6, {"m": 1}),
    ("nm", 1e-9, {"m": 1}), ("MPa", 1e6, {"kg": 1, "m": -1, "s": -2}), ("dl", 1e-4, {"m": 3}),
    ("g", 1e-3, {"kg": 1}), ("kg", 1.0, {"kg": 1}), ("s", 1.0, {"s": 1}), ("ms", 1e-3, {"s": 1}),
    ("min", 60.0, {"s": 1}), ("h", 3600.0, {"s": 1}), ("A", 1.0, {"A": 1}), ("mA", 1e-3, {"A": 1}),
    ("K", 1.0, {"K": 1}), ("mol", 1.0, {"mol": 1}), ("cd", 1.0, {"cd": 1}), ("rad", 1.0, {"rad": 1}),
    ("N", 1.0, {"kg": 1, "m": 1, "s": -2}), ("Pa", 1.0, {"kg": 1, "m": -1, "s": -2}),
    ("J", 1.0, {"kg": 1, "m": 2, "s": -2}), ("W", 1.0, {"kg": 1, "m": 2, "s": -3}),
    ("V", 1.0, {"kg": 1, "m": 2, "s": -3, "A": -1}), ("Hz", 1.0, {"s": -1}), ("l", 1e-3, {"m": 3}),
    ("ml", 1e-6, {"m": 3}), ("mmHg", MMHG, {"kg": 1, "m": -1, "s": -2}),
    ("mm/s2", 1e-3, {"m": 1, "s": -2}), ("s-1", 1.0, {"s": -1}), ("m2.s-1", 1.0, {"m": 2, "s": -1}),
    ("mm2/ms", 1e-3, {"m": 2, "s": -1}), ("1/s", 1.0, {"s": -1}), ("N.m", 1.0, {"kg": 1, "m": 2, "s": -2}),
    ("kg/m3", 1.0, {"kg": 1, "m": -3}), ("m/m", 1.0, {}), (" mm ", 1e-3, {"m": 1}),
    ("ml/min", 1e-6 / 60, {"m": 3, "s": -1}),
])
def test_unit_strings_to_si_factor_and_exponents(text, factor, exps):
    base = parse_unit(text)
    assert math.isclose(base.factor, factor, rel_tol=5e-12), base.factor  # 12 digits kept
    assert dict(base.exponents) == exps
    # exponents in the fixed BASE order, zero ones left out
    order = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
    assert [b for b, _ in base.exponents] == [b for b in order if b in exps]


def test_unit_factor_is_rounded_to_twelve_significant_digits():
    # 1e-6 / 133.322387415 = 7.500615758456563e-09 in doubles; to 12 digits 7.50061575846e-09
    assert parse_unit("ml/mmHg").factor == 7.50061575846e-09
    assert parse_unit("ml/min").factor == 1.66666666667e-08  # 1e-6 / 60
    assert parse_unit("mmHg.s/ml").factor == 133322387.415


def test_base_unit_xml_attributes():
    assert parse_unit("mm/s").xml_attributes() == {"m": "1", "s": "-1", "factor": "0.001"}
    assert parse_unit("N").xml_attributes() == {"kg": "1", "m": "1", "s": "-2"}
    assert BaseUnit(1.0, ()).xml_attributes() == {}
    assert parse_unit("kPa").xml_attributes() == {"kg": "1", "m": "-1", "s": "-2", "factor": "1000.0"}


@pytest.mark.parametrize("bad, message", [
    ("furlong", "unknown unit 'furlong'"), ("xm", "unknown unit 'xm'"), ("k", "unknown unit 'k'"),
    ("mm/s/s", "unit 'mm/s/s' has more than one '/'"), ("", "empty unit"), ("  ", "empty unit"),
    ("m^2", "cannot read 'm^2' in unit 'm^2'"), ("m..s", "cannot read '' in unit 'm..s'"),
    ("m/", "cannot read '' in unit 'm/'"),
])
def test_bad_unit_strings_name_the_problem(bad, message):
    with pytest.raises(UnitError, match=f"^{re.escape(message)}$"):
        parse_unit(bad)


# ------------------------------------------------------------------ conversions between units
PA = (1, -1, -2, 0, 0, 0, 0, 0)
KELVIN = (0, 0, 0, 0, 1, 0, 0, 0)


def test_conversion_factor_and_offset_by_hand():
    # src: SI = 2 x + 3; dst: SI = 4 y + 5 -> y = (2 x + 3 - 5) / 4 = 0.5 x - 0.5
    src, dst = UnitDef("a", KELVIN, 2.0, 3.0), UnitDef("b", KELVIN, 4.0, 5.0)
    conv, note = resolve(src, dst, "x")
    assert note is None and (conv.src, conv.dst, conv.factor, conv.offset) == ("a", "b", 0.5, -0.5)
    assert conv.apply(7.0) == 3.0  # SI 17 both ways: 2*7 + 3 = 4*3 + 5
    back, _ = resolve(dst, src, "x")
    assert (back.factor, back.offset) == (2.0, 1.0)  # x = (4 y + 5 - 3) / 2
    assert back.apply(conv.apply(11.0)) == 11.0
    # degC -> K -> degC
    degc = UnitDef("degC", KELVIN, 1.0, 273.15)
    conv, _ = resolve(degc, known("K"), "t")
    assert (conv.factor, conv.offset) == (1.0, 273.15) and conv.apply(37.0) == pytest.approx(310.15, rel=1e-15)
    # degF: SI = 5/9 x + 273.15 - 32 * 5/9; 98.6 degF = 37 degC
    degf = UnitDef("degF", KELVIN, 5 / 9, 273.15 - 32 * 5 / 9)
    conv, _ = resolve(degf, degc, "t")
    assert conv.factor == pytest.approx(5 / 9, rel=1e-15)
    assert conv.offset == pytest.approx(-32 * 5 / 9, rel=1e-13)
    assert conv.apply(98.6) == pytest.approx(37.0, rel=1e-13)
    # an offset alone is a conversion; a factor alone too
    conv, _ = resolve(UnitDef("p", KELVIN, 1.0, 1.0), UnitDef("q", KELVIN, 1.0, 0.0), "x")
    assert (conv.factor, conv.offset) == (1.0, 1.0)
    conv, _ = resolve(UnitDef("p", KELVIN, 1.0, 0.0), UnitDef("q", KELVIN, 1.0, 2.0), "x")
    assert (conv.factor, conv.offset) == (1.0, -2.0)
    conv, _ = resolve(UnitDef("Pa", PA), known("mmHg"), "x")
    assert (conv.factor, conv.offset) == (1 / MMHG, 0.0)


def test_conversion_formula_text():
    assert Conversion("degC", "K", 1.0, 273.15).describe() == "K = 1 * degC + 273.15"
    assert Conversion("K", "degC", 1.0, -273.15).describe() == "degC = 1 * K - 273.15"
    assert Conversion("Pa", "mmHg", 1 / MMHG, 0.0).describe() == "mmHg = 0.007500615758 * Pa"
    assert Conversion("a", "b", 2.0, 0.0).apply(np.array([1.0, 2.0])).tolist() == [2.0, 4.0]
    assert Conversion("a", "b", 1.0, -0.5).describe() == "b = 1 * a - 0.5"
    assert Conversion("a", "b", 1.0, 0.5).describe() == "b = 1 * a + 0.5"
    assert Conversion("a", "b", 3.0, 0.0).describe() == "b = 3 * a"


def test_unit_records_are_frozen():
    import dataclasses

    for obj, name in ((UnitDef("Pa", PA), "factor"), (Conversion("a", "b", 1.0, 0.0), "offset"),
                      (parse_unit("mm"), "factor"), (PulseShape(), "magnitude_mm")):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(obj, name, 2.0)


def test_resolve_rules_and_messages():
    same = UnitDef("Pa", PA)
    assert resolve(same, UnitDef("Pa", PA, 1000.0), "x") == (None, None)  # the same name: no conversion
    assert resolve(UnitDef("ml", (0, 3, 0, 0, 0, 0, 0, 0), 1e-6), known("cm3"), "x") == (None, None)
    assert resolve(UnitDef("bpm", None), UnitDef("bpm", None), "x") == (None, BY_NAME)
    assert resolve(UnitDef("Pa", PA), UnitDef("Pa", None), "x") == (None, BY_NAME)
    assert resolve(UnitDef("Pa", None), UnitDef("Pa", PA), "x") == (None, BY_NAME)
    assert resolve(None, same, "x") == (None, UNCHECKED)
    assert resolve(same, None, "x") == (None, UNCHECKED)
    assert resolve(UnitDef("", None), same, "x") == (None, UNCHECKED)
    assert resolve(same, UnitDef("", PA), "x") == (None, UNCHECKED)
    with pytest.raises(UnitMismatch, match=r"^c: both ends say 'Pa' but define it differently "
                                           r"\(kg\.m-1\.s-2 and m\)$"):
        resolve(same, UnitDef("Pa", (0, 1, 0, 0, 0, 0, 0, 0)), "c")
    with pytest.raises(UnitMismatch, match=r"^c: both ends say 'Pa' but define it differently "
                                           r"\(m and kg\.m-1\.s-2\)$"):
        resolve(UnitDef("Pa", (0, 1, 0, 0, 0, 0, 0, 0)), same, "c")
    with pytest.raises(UnitMismatch, match=r"^c: unit 'bpm' cannot be converted to 'Pa' \('bpm' has no "
                                           r"BaseUnit definition\)$"):
        resolve(UnitDef("bpm", None), same, "c")
    with pytest.raises(UnitMismatch, match=r"^c: unit 'Pa' cannot be converted to 'bpm' \('bpm' has no "
                                           r"BaseUnit definition\)$"):
        resolve(same, UnitDef("bpm", None), "c")
    with pytest.raises(UnitMismatch, match=r"^c: unit 'a' cannot be converted to 'b' \('a' and 'b' have no "
                                           r"BaseUnit definition\)$"):
        resolve(UnitDef("a", None), UnitDef("b", None), "c")
    with pytest.raises(UnitMismatch, match=r"^c: unit 'V' \(kg\.m2\.s-3\.A-1\) cannot be converted to "
                                           r"'mmHg' \(kg\.m-1\.s-2\)$"):
        resolve(known("V"), known("mmHg"), "c")
    with pytest.raises(UnitMismatch, match=r"^c: unit 'mmHg' \(kg\.m-1\.s-2\) cannot be converted to "
                                           r"'V' \(kg\.m2\.s-3\.A-1\)$"):
        resolve(known("mmHg"), known("V"), "c")  # exponents that sort before the other's
    with pytest.raises(UnitMismatch, match=r"\(1\) cannot be converted to 'Hz' \(s-1\)"):
        resolve(known("1"), known("Hz"), "c")


def test_unit_definitions_read_and_named():
    mm = known("mmHg")
    assert (mm.name, mm.exponents, mm.factor, mm.offset, mm.defined) == ("mmHg", PA, MMHG, 0.0, True)
    bpm = known("bpm")
    assert (bpm.exponents, bpm.defined, bpm.base()) == (None, False, "no definition")
    assert known("1").base() == "1" and known("1").exponents == (0,) * 8
    assert UnitDef("Pa", PA).base() == "kg.m-1.s-2"
    assert known("V").base() == "kg.m2.s-3.A-1"
    assert known("mm/s").base() == "m.s-1" and known("mm/s").factor == 1e-3
    assert ROLE_UNITS["icp"] == "mmHg" and ROLE_UNITS["position"] == "mm"


def test_fmu_units_from_a_model_description(tmp_path):
    """fmpy's reader on a model description with four UnitDefinitions."""
    import fmpy

    xml = tmp_path / "modelDescription.xml"
    xml.write_text(textwrap.dedent("""\
        <?xml version="1.0" encoding="UTF-8"?>
        <fmiModelDescription fmiVersion="2.0" modelName="U" guid="{00000000-0000-0000-0000-000000000001}"
                             numberOfEventIndicators="0">
          <CoSimulation modelIdentifier="U"/>
          <UnitDefinitions>
            <Unit name="degC"><BaseUnit K="1" offset="273.15"/></Unit>
            <Unit name="bar"><BaseUnit kg="1" m="-1" s="-2" factor="100000"/></Unit>
            <Unit name="rpm"><BaseUnit rad="1" s="-1" factor="0.10471975511965977"/></Unit>
            <Unit name="thing"/>
          </UnitDefinitions>
          <ModelVariables>
            <ScalarVariable name="x" valueReference="0" causality="output" variability="continuous"
                            initial="exact"><Real start="0" unit="degC"/></ScalarVariable>
          </ModelVariables>
          <ModelStructure><Outputs><Unknown index="1"/></Outputs></ModelStructure>
        </fmiModelDescription>
        """))
    units = fmu_units(fmpy.read_model_description(str(xml), validate=False))
    assert units["degC"] == UnitDef("degC", KELVIN, 1.0, 273.15)
    assert units["bar"] == UnitDef("bar", PA, 1e5, 0.0)
    assert units["rpm"] == UnitDef("rpm", (0, 0, -1, 0, 0, 0, 0, 1), math.pi / 30, 0.0)
    assert units["thing"] == UnitDef("thing", None)
    conv, _ = resolve(units["bar"], known("mmHg"), "x")  # 1 bar = 750.06 mmHg
    assert conv.factor == pytest.approx(1e5 / MMHG, rel=1e-14) and conv.offset == 0.0
