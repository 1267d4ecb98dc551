"""Clinical waveform metrics on synthetic signals whose answers are known by construction."""
from __future__ import annotations

import numpy as np
import pytest

from icpwb.cosim.results import waveform as wf

DT = 1e-3


def beats_at(rate_hz: float, duration: float, first: float = 0.0) -> np.ndarray:
    return first + np.arange(0.0, duration - first + 1e-9, 1.0 / rate_hz)


@pytest.mark.parametrize("rate_hz", [1.0, 1.3, 2.0])  # 1.3 Hz: a non-integer number of samples
def test_amp_of_a_sine_is_its_amplitude(rate_hz):
    t = np.arange(0.0, 10.0, DT)
    a = 1.7
    p = 12.0 + a * np.sin(2 * np.pi * rate_hz * t + 0.4)
    amps = wf.beat_amplitudes(t, p, beats_at(rate_hz, 10.0))
    assert amps.size >= 9
    assert np.allclose(amps, a, rtol=2e-3)


def test_amp_ignores_the_harmonics_that_peak_to_peak_counts():
    t = np.arange(0.0, 5.0, DT)
    f = 1.25
    p = 10 + 1.0 * np.cos(2 * np.pi * f * t) + 0.8 * np.cos(4 * np.pi * f * t) + 0.5 * np.sin(6 * np.pi * f * t)
    amps = wf.beat_amplitudes(t, p, beats_at(f, 5.0))
    assert np.allclose(amps, 1.0, rtol=2e-3)
    beat = p[(t >= 0) & (t < 1 / f)]
    assert np.ptp(beat) > 2.5  # peak-to-peak sees all three harmonics


def gauss(t, c, s):
    return np.exp(-0.5 * ((t - c) / s) ** 2)


@pytest.mark.parametrize("h1, h2", [(2.0, 1.4), (1.0, 1.5), (1.2, 1.2)])
def test_p2_p1_of_two_separated_bumps_is_the_ratio_of_their_heights(h1, h2):
    """Beat of 1 s from its R peak: foot at 0, P1 at 0.25 s, P2 at 0.45 s, narrow enough
    (sigma 0.03 s) that each peak's height is its own to 1e-6."""
    t = np.arange(0.0, 1.0, DT)
    p = 8.0 + h1 * gauss(t, 0.25, 0.03) + h2 * gauss(t, 0.45, 0.03)
    foot, i1, i2 = wf.p1_p2(p)
    assert t[i1] == pytest.approx(0.25, abs=DT) and t[i2] == pytest.approx(0.45, abs=DT)
    assert wf.p2_p1_ratio(p) == pytest.approx(h2 / h1, rel=1e-4)


def test_a_p1_that_is_only_a_shoulder_on_the_upstroke_is_found():
    """P1 merged into the upstroke of a dominant P2 (no local maximum of its own): it is the
    rising shoulder, where the slope dips towards zero, near the P1 bump's centre."""
    t = np.arange(0.0, 1.0, DT)
    p = 8.0 + 0.8 * gauss(t, 0.25, 0.04) + 2.0 * gauss(t, 0.38, 0.06)
    d = np.diff(p)
    i = np.arange(1, d.size)
    assert np.count_nonzero((d[i - 1] > 0) & (d[i] <= 0)) == 1  # a single local maximum
    foot, i1, i2 = wf.p1_p2(p)
    assert abs(t[i1] - 0.25) < 0.04
    assert abs(t[i2] - 0.38) < 0.02
    assert wf.p2_p1_ratio(p) > 1.5


def test_p2_p1_is_nan_without_two_peaks():
    t = np.arange(0.0, 1.0, DT)
    assert np.isnan(wf.p2_p1_ratio(5 + gauss(t, 0.3, 0.05)))


def test_p2_p1_per_beat_over_a_train():
    t = np.arange(0.0, 6.0, DT)
    phase = t % 1.0
    p = 8.0 + 2.0 * gauss(phase, 0.25, 0.03) + 1.0 * gauss(phase, 0.45, 0.03)
    ratios = wf.beat_p2_p1(t, p, beats_at(1.0, 6.0))
    assert ratios.size == 6
    assert np.allclose(ratios, 0.5, rtol=1e-4)


def amp_mean_signal(amp_of_mean, windows=45, window_s=6.0, f=1.0):
    """A sine at f whose mean steps every window (pseudo-random levels) and whose amplitude
    is amp_of_mean(mean) in that window."""
    rng = np.random.default_rng(3)
    levels = 10 + 3 * rng.random(windows)
    t = np.arange(0.0, windows * window_s, DT)
    k = np.minimum((t // window_s).astype(int), windows - 1)
    p = levels[k] + amp_of_mean(levels[k]) * np.sin(2 * np.pi * f * t)
    return t, p, beats_at(f, t[-1] + DT)


def test_rap_is_one_when_amp_follows_the_mean():
    t, p, b = amp_mean_signal(lambda m: 0.1 * (m - 4.0))
    assert wf.rap(t, p, b) == pytest.approx(1.0, abs=1e-6)


def test_rap_is_minus_one_when_amp_falls_with_the_mean():
    t, p, b = amp_mean_signal(lambda m: 3.0 - 0.2 * m)
    assert wf.rap(t, p, b) == pytest.approx(-1.0, abs=1e-6)


def test_rap_needs_a_long_enough_record():
    t, p, b = amp_mean_signal(lambda m: 0.1 * m, windows=30)
    assert wf.rap(t, p, b) is None  # 30 windows of 6 s < the 40 asked for
    assert wf.rap(t, p, b, n_windows=25) == pytest.approx(1.0, abs=1e-6)


def test_mean_rise_is_measured_against_the_rest_just_before():
    """A baseline drifting down 0.01 mmHg/s and a +0.3 mmHg step over [50, 60) s: against
    the 10 s of rest just before the window the rise is the step plus the drift between the
    two windows' centres (-0.1 mmHg), not the drift since t = 0."""
    t = np.arange(0.0, 60.0, DT)
    p = 15.0 - 0.01 * t + np.where(t >= 50.0, 0.3, 0.0)
    rest = 15.0 - 0.01 * 45.0
    expected = 100 * ((15.0 - 0.01 * 55.0 + 0.3) - rest) / rest
    assert wf.rest_mean(t, p, 50.0, 10.0) == pytest.approx(rest, abs=1e-5)
    assert wf.mean_rise_vs_rest_pct(t, p, 50.0, 60.0, 10.0) == pytest.approx(expected, abs=1e-4)


def test_bad_windows_are_named():
    t = np.arange(0.0, 2.0, DT)
    with pytest.raises(ValueError, match="not after its start"):
        wf.first_harmonic_amplitude(t, np.ones_like(t), 1.0, 1.0)
    with pytest.raises(ValueError, match="rest period"):
        wf.rest_mean(t, np.ones_like(t), 0.0, 1.0)


def test_summary_fields():
    t = np.arange(0.0, 8.0, DT)
    phase = t % 1.0
    p = 8.0 + 2.0 * gauss(phase, 0.25, 0.03) + 1.5 * gauss(phase, 0.45, 0.03)
    s = wf.waveform_summary(t, p, beats_at(1.0, 8.0))
    assert s["p2_p1"] == pytest.approx(0.75, rel=1e-4)
    # fundamental of the bump train: 2*h*sqrt(2*pi)*sigma*exp(-(2*pi*sigma)^2/2) per bump, summed as phasors
    c = [2 * h * np.sqrt(2 * np.pi) * 0.03 * np.exp(-0.5 * (2 * np.pi * 0.03) ** 2) * np.exp(-2j * np.pi * mu)
         for h, mu in ((2.0, 0.25), (1.5, 0.45))]
    assert s["amp_mmHg"] == pytest.approx(abs(sum(c)), rel=1e-3)
    assert "rap" not in s  # 8 s is too short


def test_beat_table_holds_amp_p2_p1_and_the_wave_times():
    """/beats' per-beat columns on a train whose waves are known, 1.2 s beats: a foot 0.1
    below the floor of 8 at 0.05 s, P1 of height 2 at 0.25 s, P2 of 1.5 at 0.45 s."""
    from icpwb.cosim.results.beats import COLUMNS, per_beat
    rr = 1.2
    waves = ((-0.1, 0.05, 0.01), (2.0, 0.25, 0.03), (1.5, 0.45, 0.03))  # (height, centre, sigma)
    t = np.arange(0.0, 6 * rr, DT)
    p = 8.0 + sum(h * gauss(t % rr, mu, sd) for h, mu, sd in waves)
    table = per_beat(t, p, np.arange(0.0, 6 * rr + 1e-9, rr))
    assert list(table) == [name for name, _ in COLUMNS] and table["start_s"].size == 6
    np.testing.assert_allclose(table["p1_s"], 0.25, atol=DT)
    np.testing.assert_allclose(table["p2_s"], 0.45, atol=DT)
    np.testing.assert_allclose(table["p2_p1"], 1.6 / 2.1, rtol=1e-4)
    np.testing.assert_allclose(table["p2p"], 2.1, atol=1e-3)
    # each bump's Fourier coefficient at 1/rr, summed as phasors
    c = sum(2 * h * np.sqrt(2 * np.pi) * sd * np.exp(-0.5 * (2 * np.pi * sd / rr) ** 2)
            * np.exp(-2j * np.pi * mu / rr) / rr for h, mu, sd in waves)
    np.testing.assert_allclose(table["amp"], abs(c), rtol=1e-3)


def test_beat_without_waves_has_nan_times():
    t = np.arange(0.0, 1.0, DT)
    amp, ratio, t1, t2 = wf.beat_waves(t, 5 + gauss(t, 0.3, 0.05), 0.0, 1.0)
    assert np.isnan(ratio) and np.isnan(t1) and np.isnan(t2) and amp > 0
