"""The QRS detector's thresholds and timing rules (icpwb.control.trigger), tick by tick.

The detector's integrated signal is recomputed independently, with scipy: the
Butterworth band-pass of scipy.signal.butter / lfilter, a first difference, squaring and
a 150 ms moving mean. Against that signal each rule of Pan & Tompkins (1985), as the
module's docstring states them, is checked on a synthetic ECG (Gaussian QRS complexes
and T waves, a little seeded noise):

* learning: SPKI = max, NPKI = median of the first `learn_s` of the integrated signal;
* THRESHOLD = NPKI + 0.25 (SPKI - NPKI) after every update;
* a detection on the tick the signal crosses the threshold upwards, outside the
  refractory period; the lobe's peak then updates SPKI by 1/8, every other local
  maximum updates NPKI by 1/8;
* RR intervals from interpolated crossings: their median, or a Theil-Sen line
  (scipy.stats.theilslopes) extrapolated one beat when the last four are in order;
* search-back after 1.66 RR: the largest noise peak, above half the threshold, updates
  SPKI by 1/4; re-learning after `relearn_s` without any beat.

Pure and fast (no FMU): the mutation run's tests for control/trigger.py (docs/mutation.md).
"""
from __future__ import annotations

from statistics import median

import numpy as np
import pytest
from scipy.signal import butter, lfilter

from icpwb.control.trigger import QRSDetector, match_beats

FS = 100.0


def ecg(beats_s, stop_s: float, fs: float = FS, amps=None, noise_mV: float = 0.01,
        seed: int = 5) -> np.ndarray:
    """QRS complexes (Gaussian, sigma 12 ms) at `beats_s` with amplitudes `amps` [mV],
    T waves (0.25 mV, sigma 40 ms) 250 ms after each, white noise."""
    t = np.arange(round(stop_s * fs)) / fs
    amps = np.ones(len(beats_s)) if amps is None else np.asarray(amps, float)
    x = np.zeros_like(t)
    for b, a in zip(beats_s, amps):
        x += a * np.exp(-0.5 * ((t - b) / 0.012) ** 2)
        x += 0.25 * a * np.exp(-0.5 * ((t - b - 0.25) / 0.04) ** 2)
    return x + np.random.default_rng(seed).normal(0.0, noise_mV, t.size)


def integrated(x: np.ndarray, fs: float = FS, band=(5.0, 15.0), order: int = 2,
               window_s: float = 0.15) -> np.ndarray:
    """Pan-Tompkins stages 1-4 with scipy: band-pass, first difference, square, moving mean."""
    b, a = butter(order, band, btype="bandpass", fs=fs)
    f = lfilter(b, a, x)
    d = np.diff(f, prepend=0.0)
    n = max(1, round(window_s * fs))
    return np.convolve(d * d, np.ones(n))[:x.size] / n


def run(det: QRSDetector, x: np.ndarray) -> dict[str, np.ndarray]:
    """Feed x sample by sample; per tick: hit, and the state before and after."""
    keys = ("spki", "npki", "threshold", "n_searchback", "n_relearn", "learning")
    before = {k: [] for k in keys}
    after = {k: [] for k in keys}
    hits = []
    for v in x:
        for k in keys:
            before[k].append(getattr(det, k))
        hits.append(det.update(float(v)))
        for k in keys:
            after[k].append(getattr(det, k))
    out = {"hit": np.array(hits)}
    out |= {f"{k}_before": np.array(v, float) for k, v in before.items()}
    out |= {k: np.array(v, float) for k, v in after.items()}
    return out


def crossing_s(y: np.ndarray, n: int, threshold: float, fs: float = FS) -> float:
    """The threshold crossing between samples n-1 and n, linearly interpolated [s]."""
    return (n - (y[n] - threshold) / (y[n] - y[n - 1])) / fs


REL = 1e-9  # the detector sums in another order than numpy: rounding only


# ---------------------------------------------------------------------------- learning
def test_learning_phase_sets_spki_npki_and_the_threshold():
    x = ecg(0.5 + 0.8 * np.arange(12), 10.0)
    y = integrated(x)
    det = QRSDetector(fs=FS)
    tr = run(det, x)
    n_learn = 200  # learn_s 2 s at 100 Hz
    assert tr["learning"][:n_learn - 1].all() and not tr["learning"][n_learn - 1]
    assert np.isinf(tr["threshold"][:n_learn - 1]).all()
    assert not tr["hit"][:n_learn].any()
    spki, npki = tr["spki"][n_learn - 1], tr["npki"][n_learn - 1]
    assert spki == pytest.approx(np.max(y[:n_learn]), rel=REL)
    assert npki == pytest.approx(np.median(y[:n_learn]), rel=REL)
    assert tr["threshold"][n_learn - 1] == pytest.approx(npki + 0.25 * (spki - npki), rel=REL)
    assert 0.0 < npki < 0.01 * spki  # the QRS lobes cover few samples: the median is noise


def test_threshold_is_a_quarter_of_the_way_from_noise_to_signal_after_every_update():
    x = ecg(0.5 + 0.8 * np.arange(24), 20.0)
    tr = run(QRSDetector(fs=FS), x)
    live = tr["learning"] == 0
    s, n, th = tr["spki"][live], tr["npki"][live], tr["threshold"][live]
    np.testing.assert_allclose(th, n + 0.25 * (s - n), rtol=1e-14)
    assert np.all(th > n) and np.all(th < s)
    # by hand, for the final levels: (SPKI, NPKI) -> NPKI + (SPKI - NPKI) / 4
    det = QRSDetector(fs=FS)
    run(det, x)
    assert det.threshold == pytest.approx(0.75 * det.npki + 0.25 * det.spki, rel=1e-14)


def test_detections_and_the_peak_level_updates():
    beats = 0.5 + 0.8 * np.arange(24)
    x = ecg(beats, 20.0)
    y = integrated(x)
    tr = run(QRSDetector(fs=FS), x)
    hits = np.flatnonzero(tr["hit"])
    # every beat after the learning phase, nothing else, each on its upward crossing
    m = match_beats(beats, hits / FS, 0.1, window=(2.0, 19.9))
    assert (m["sensitivity"], m["ppv"]) == (1.0, 1.0)
    for n in hits:
        th = tr["threshold_before"][n]
        assert y[n] > th * (1 - REL) and y[n - 1] <= th * (1 + REL), n
    # the lobe's peak updates SPKI by 1/8 once the signal fell to half of it
    spki_changes = np.flatnonzero(np.diff(tr["spki"]) != 0) + 1
    spki_changes = spki_changes[spki_changes > 199]
    assert spki_changes.size == hits.size
    for n_hit, n in zip(hits, spki_changes):
        peak = np.max(y[n_hit:n])
        assert tr["spki"][n] == pytest.approx(0.125 * peak + 0.875 * tr["spki"][n - 1], rel=REL)
        assert y[n] < 0.5 * peak * (1 + REL)
        assert np.all(y[n_hit + 1:n] >= 0.5 * np.maximum.accumulate(y[n_hit:n - 1]) * (1 - REL))
        assert n - n_hit <= 25  # within the refractory period (0.25 s)
    # every other local maximum outside the refractory period updates NPKI by 1/8
    npki_changes = np.flatnonzero(np.diff(tr["npki"]) != 0) + 1
    npki_changes = npki_changes[npki_changes > 199]
    assert npki_changes.size > 20
    for n in npki_changes:
        assert y[n - 1] > y[n] and y[n - 1] >= y[n - 2]
        assert tr["npki"][n] == pytest.approx(0.125 * y[n - 1] + 0.875 * tr["npki"][n - 1], rel=REL)
        last = hits[hits < n]
        assert last.size == 0 or n - last[-1] > 25
    # local maxima inside the refractory period leave NPKI alone
    peaks = [n for n in range(201, y.size) if y[n - 1] > y[n] and y[n - 1] >= y[n - 2]]
    inside = [n for n in peaks if np.any((n - hits > 0) & (n - hits <= 25))]
    assert inside and not set(inside) & set(npki_changes)


def test_refractory_period_after_a_detection():
    """A second complex 0.2 s after a beat falls in the 0.25 s refractory period; one
    0.3 s after it is detected."""
    base = list(0.5 + 0.8 * np.arange(5))  # learning
    beats = base + [4.5, 4.7, 5.5, 5.8, 6.6]
    x = ecg(sorted(beats), 8.0)
    tr = run(QRSDetector(fs=FS), x)
    hits = np.flatnonzero(tr["hit"]) / FS
    near = lambda t: np.any(np.abs(hits - t - 0.03) < 0.03)  # noqa: E731
    assert near(4.5) and not near(4.7)
    assert near(5.5) and near(5.8) and near(6.6)
    # with no refractory period the extra complex at 4.7 s is a beat too
    hits0 = np.flatnonzero(run(QRSDetector(fs=FS, refractory_s=0.0), x)["hit"]) / FS
    assert np.any(np.abs(hits0 - 4.73) < 0.03)
    # still one detection per complex: a trigger needs the signal to cross upwards again
    m = match_beats(sorted(beats), hits0, 0.06, window=(2.0, 7.9))
    assert (m["sensitivity"], m["ppv"]) == (1.0, 1.0) and m["n_detected"] == m["n_true"] == 8


# ---------------------------------------------------------------------------- RR
def _intervals(y, tr, hits):
    t = [crossing_s(y, n, tr["threshold_before"][n]) for n in hits]
    return np.diff(t)


def test_rr_is_the_median_of_interpolated_crossing_intervals():
    rng = np.random.default_rng(2)
    rr = 0.8 + rng.uniform(-0.04, 0.04, 30)  # jitter, no trend
    beats = 0.5 + np.concatenate(([0.0], np.cumsum(rr)))
    x = ecg(beats, beats[-1] + 0.5)
    y = integrated(x)
    det = QRSDetector(fs=FS, rr_trend=False)
    tr = run(det, x)
    hits = np.flatnonzero(tr["hit"])
    iv = _intervals(y, tr, hits)
    assert det.rr_s == pytest.approx(median(iv[-8:]), rel=1e-9)  # rr_history 8
    assert det.rr_s == pytest.approx(0.8, abs=0.03)
    # with the trend on, intervals in no order keep the median
    steps = np.diff(iv[-4:])
    assert not (np.all(steps > 0) or np.all(steps < 0))
    trend = QRSDetector(fs=FS)
    run(trend, x)
    assert trend.rr_s == pytest.approx(median(iv[-8:]), rel=1e-9)
    det3 = QRSDetector(fs=FS, rr_trend=False, rr_history=3)
    run(det3, x)
    assert det3.rr_s == pytest.approx(median(iv[-3:]), rel=1e-9)


def _ramped_rate(rr: np.ndarray):
    """An ECG with the given RR intervals through a detector: (x, detector, hit indices, intervals)."""
    beats = 0.5 + np.concatenate(([0.0], np.cumsum(rr)))
    x = ecg(beats, beats[-1] + 0.5)
    det = QRSDetector(fs=FS, learn_s=2.5)
    tr = run(det, x)
    hits = np.flatnonzero(tr["hit"])
    return x, det, hits, _intervals(integrated(x), tr, hits)


def test_rr_trend_is_a_theil_sen_line_extrapolated_one_beat():
    from scipy.stats import theilslopes  # here: scipy.stats takes a second to import

    rr = np.linspace(1.1, 0.6, 16)  # a rate that rises steadily
    x, det, hits, iv = _ramped_rate(rr)
    iv = iv[-8:]
    slope, intercept, _, _ = theilslopes(iv, np.arange(iv.size), method="joint")
    assert det.rr_s == pytest.approx(intercept + slope * iv.size, rel=1e-9)
    assert det.rr_s < median(iv) - 0.05  # the median lags the rising rate
    assert det.rr_s == pytest.approx(rr[-1] - (rr[0] - rr[1]), abs=0.02)  # the next interval
    # a history of four intervals: the line through those four
    short = QRSDetector(fs=FS, learn_s=2.5, rr_history=4)
    run(short, x)
    slope4, intercept4, _, _ = theilslopes(iv[-4:], np.arange(4), method="joint")
    assert short.rr_s == pytest.approx(intercept4 + slope4 * 4, rel=1e-9)
    flat = QRSDetector(fs=FS, learn_s=2.5, rr_trend=False)
    run(flat, x)
    assert flat.rr_s == pytest.approx(median(iv), rel=1e-9)


def test_rr_trend_of_a_slowing_rate_and_before_four_intervals():
    from scipy.stats import theilslopes

    rr = np.linspace(0.6, 1.0, 12)  # a rate that falls steadily
    x, det, hits, iv = _ramped_rate(rr)
    slope, intercept, _, _ = theilslopes(iv[-8:], np.arange(8), method="joint")
    assert det.rr_s == pytest.approx(intercept + slope * 8, rel=1e-9)
    # two and three intervals (fewer than four): the median, no trend yet
    for k in (2, 3):
        early = QRSDetector(fs=FS, learn_s=2.5)
        run(early, x[:hits[k] + 1])
        assert early.rr_s == pytest.approx(median(iv[:k]), rel=1e-9)


def test_rr_needs_two_detections():
    x = ecg(0.5 + 0.8 * np.arange(4), 3.2)  # learning until 2 s, then beats at 2.1 and 2.9 s
    det = QRSDetector(fs=FS)
    tr = run(det, x[:270])
    assert tr["hit"].sum() == 1 and det.rr_s is None
    run(det, x[270:])
    assert det.n_detections == 2 and det.rr_s == pytest.approx(0.8, abs=0.01)


# ---------------------------------------------------------------------------- search-back, re-learning
def test_search_back_finds_a_beat_below_the_threshold():
    """QRS amplitude 1 until 10 s, then 0.45 (lobe energy about 0.2 x, below the
    threshold's 0.25 x, above half of it)."""
    beats = 0.5 + 0.8 * np.arange(30)
    amps = np.where(beats < 10.0, 1.0, 0.45)
    x = ecg(beats, 24.0, amps=amps)
    y = integrated(x)
    det = QRSDetector(fs=FS)
    tr = run(det, x)
    sb = np.flatnonzero(np.diff(tr["n_searchback"]) > 0) + 1
    assert sb.size >= 1 and det.n_searchback == sb.size
    hits = np.flatnonzero(tr["hit"])
    n = sb[0]
    last = hits[hits < n][-1]
    rr = median(_intervals(y, tr, hits[hits < n])[-8:])
    # the first tick more than 1.66 RR after the last beat
    assert n - last > 1.66 * rr * FS >= n - 1 - last
    # the candidate: the largest local maximum since the refractory period ended
    cand = max(y[j] for j in range(last + 25, n) if y[j] > y[j + 1] and y[j] >= y[j - 1])
    assert cand > 0.5 * tr["threshold_before"][n]
    assert tr["spki"][n] == pytest.approx(0.25 * cand + 0.75 * tr["spki"][n - 1], rel=REL)
    assert tr["threshold"][n] == pytest.approx(tr["npki"][n] + 0.25 * (tr["spki"][n] - tr["npki"][n]), rel=1e-14)
    assert not tr["hit"][n]  # found late: no trigger
    # the threshold comes down to the small beats: detected again, no false detection
    m = match_beats(beats, hits / FS, 0.1, window=(16.0, 23.9))
    assert (m["sensitivity"], m["ppv"]) == (1.0, 1.0)
    assert det.n_relearn == 0


def test_relearning_after_relearn_s_without_any_beat():
    """Amplitude 0.2 from 10 s on: lobe energy 0.04 x, below half the threshold; the
    detector learns again relearn_s after the last beat it found."""
    beats = 0.5 + 0.8 * np.arange(30)
    amps = np.where(beats < 10.0, 1.0, 0.2)
    x = ecg(beats, 24.0, amps=amps, noise_mV=0.002)
    y = integrated(x)
    det = QRSDetector(fs=FS)
    tr = run(det, x)
    assert det.n_relearn == 1 and det.n_searchback == 0
    n = int(np.flatnonzero(np.diff(tr["n_relearn"]) > 0)[0]) + 1
    hits = np.flatnonzero(tr["hit"])
    last = hits[hits < n][-1]
    assert n - last == 501  # more than relearn_s = 5 s (500 ticks) after the last beat
    assert not tr["hit"][n:n + 200].any()  # no detection on the re-learning tick, nor while learning
    # learning again from the tick of the re-learning on, for learn_s
    assert tr["learning"][n:n + 199].all() and not tr["learning"][n + 199]
    assert tr["spki"][n + 199] == pytest.approx(np.max(y[n:n + 200]), rel=REL)
    assert tr["npki"][n + 199] == pytest.approx(np.median(y[n:n + 200]), rel=REL)
    m = match_beats(beats, hits / FS, 0.1, window=((n + 200) / FS, 23.9))
    assert m["n_true"] >= 8 and (m["sensitivity"], m["ppv"]) == (1.0, 1.0)
    never = QRSDetector(fs=FS, relearn_s=None)
    assert run(never, x)["n_relearn"].max() == 0


def test_relearning_is_timed_from_the_beat_the_search_back_found():
    """One beat at 0.45 (found late by the search-back), then beats at 0.1: the detector
    learns again relearn_s after that beat's peak, not after the last trigger."""
    beats = 0.5 + 0.8 * np.arange(30)
    amps = np.where(beats < 10.0, 1.0, np.where(beats < 10.5, 0.45, 0.1))
    x = ecg(beats, 24.0, amps=amps, noise_mV=0.002)
    y = integrated(x)
    det = QRSDetector(fs=FS)
    tr = run(det, x)
    sb = np.flatnonzero(np.diff(tr["n_searchback"]) > 0) + 1
    rl = np.flatnonzero(np.diff(tr["n_relearn"]) > 0) + 1
    assert sb.size == 1 and rl.size >= 1
    hits = np.flatnonzero(tr["hit"])
    last = hits[hits < sb[0]][-1]
    cand = max((j for j in range(last + 25, sb[0]) if y[j] > y[j + 1] and y[j] >= y[j - 1]), key=lambda j: y[j])
    assert not np.any((hits > sb[0]) & (hits < rl[0]))
    assert rl[0] - cand == 501


def test_a_window_of_one_sample():
    """window_s below half a sample: the integrator is one sample long (the squared slope)."""
    x = ecg(0.5 + 0.8 * np.arange(6), 4.0)
    y = integrated(x, window_s=0.004)
    det = QRSDetector(fs=FS, window_s=0.004)
    tr = run(det, x)
    assert tr["spki"][199] == pytest.approx(np.max(y[:200]), rel=REL)
    assert tr["npki"][199] == pytest.approx(np.median(y[:200]), rel=REL)


def test_a_learning_window_shorter_than_the_integrator_starts_from_zeros():
    """learn_s 0.1 s (10 samples) < window 0.15 s: every learnt sample still averages the
    integrator's initial zeros, as scipy's convolution with zero history does."""
    x = ecg([0.05, 0.85, 1.65], 2.0)
    y = integrated(x)
    tr = run(QRSDetector(fs=FS, learn_s=0.1), x)
    assert tr["learning"][8] and not tr["learning"][9]
    assert tr["spki"][9] == pytest.approx(np.max(y[:10]), rel=REL)
    assert tr["npki"][9] == pytest.approx(np.median(y[:10]), rel=REL)


def test_a_flat_line_keeps_the_detector_learning_and_learning_restarts_on_signal():
    x = np.concatenate([np.zeros(250), ecg(0.5 + 0.8 * np.arange(10), 8.0)])
    y = integrated(x)
    det = QRSDetector(fs=FS)
    tr = run(det, x)
    # the first window (samples 0-199) is flat: discarded; the next one, 200-399, is learnt
    assert tr["learning"][:399].all() and not tr["learning"][399]
    assert tr["spki"][399] == pytest.approx(np.max(y[200:400]), rel=REL)
    assert tr["npki"][399] == pytest.approx(np.median(y[200:400]), rel=REL)


# ---------------------------------------------------------------------------- robustness, parameters
def test_non_finite_samples_hold_the_last_finite_one():
    x = ecg(0.5 + 0.8 * np.arange(12), 10.0)
    held = x.copy()
    bad = x.copy()
    for i, v in ((300, np.nan), (301, np.nan), (450, np.inf), (600, -np.inf)):
        bad[i] = v
        held[i] = held[i - 1]
    a, b = run(QRSDetector(fs=FS), bad), run(QRSDetector(fs=FS), held)
    for k in ("hit", "spki", "npki", "threshold"):
        np.testing.assert_array_equal(a[k], b[k])


def test_a_non_finite_first_sample_holds_zero():
    """Before any finite sample the held value is 0.0: a leading dropout reads as 0 mV."""
    x = ecg(0.5 + 0.8 * np.arange(12), 10.0)
    bad, held = x.copy(), x.copy()
    bad[:2], held[:2] = (np.nan, np.inf), (0.0, 0.0)
    a, b = run(QRSDetector(fs=FS), bad), run(QRSDetector(fs=FS), held)
    for k in ("hit", "spki", "npki", "threshold"):
        np.testing.assert_array_equal(a[k], b[k])


@pytest.mark.parametrize("fs, band, order", [(200.0, (5.0, 15.0), 2), (100.0, (8.0, 20.0), 1),
                                             (250.0, (5.0, 30.0), 3)])
def test_filter_parameters_follow_scipy(fs, band, order):
    x = ecg(0.5 + 0.8 * np.arange(12), 10.0, fs=fs)
    y = integrated(x, fs=fs, band=band, order=order, window_s=0.12)
    det = QRSDetector(fs=fs, band_hz=band, order=order, window_s=0.12, learn_s=1.5)
    tr = run(det, x)
    n_learn = round(1.5 * fs)
    assert not tr["learning"][n_learn - 1] and tr["learning"][n_learn - 2]
    assert tr["spki"][n_learn - 1] == pytest.approx(np.max(y[:n_learn]), rel=REL)
    assert tr["npki"][n_learn - 1] == pytest.approx(np.median(y[:n_learn]), rel=REL)


def test_reset_forgets_everything():
    x = ecg(0.5 + 0.8 * np.arange(12), 10.0)
    det = QRSDetector(fs=FS)
    first = run(det, x)
    assert det.n_detections == first["hit"].sum() > 5 and det.rr_s is not None
    det.reset()
    assert det.learning and det.rr_s is None and det.n_detections == det.n_searchback == det.n_relearn == 0
    assert (det.spki, det.npki, det.threshold) == (0.0, 0.0, float("inf"))
    again = run(det, x)
    for k in ("hit", "spki", "npki", "threshold"):
        np.testing.assert_array_equal(again[k], first[k])


@pytest.mark.parametrize("kwargs, message", [
    ({"fs": 0.0}, r"fs must be > 0, got 0.0"),
    ({"fs": -1.0}, r"fs must be > 0, got -1.0"),
    ({"band_hz": (15.0, 5.0)}, r"band_hz must satisfy 0 < low < high < fs/2 = 50.0, got \(15.0, 5.0\)"),
    ({"band_hz": (5.0, 50.0)}, r"band_hz must satisfy 0 < low < high < fs/2 = 50.0"),
    ({"band_hz": (0.0, 15.0)}, r"band_hz must satisfy"),
    ({"band_hz": (10.0, 10.0)}, r"band_hz must satisfy 0 < low < high < fs/2 = 50.0, got \(10.0, 10.0\)"),
    ({"band_hz": (5.0, 60.0)}, r"band_hz must satisfy 0 < low < high < fs/2 = 50.0, got \(5.0, 60.0\)"),
    ({"band_hz": (-1.0, 15.0)}, r"band_hz must satisfy 0 < low < high < fs/2 = 50.0, got \(-1.0, 15.0\)"),
    ({"window_s": -0.1}, r"refractory_s must be >= 0, window_s and learn_s > 0"),
    ({"learn_s": -1.0}, r"refractory_s must be >= 0, window_s and learn_s > 0"),
    ({"relearn_s": -1.0}, r"relearn_s must be > 0 or None, got -1.0"),
    ({"window_s": 0.0}, r"refractory_s must be >= 0, window_s and learn_s > 0"),
    ({"learn_s": 0.0}, r"refractory_s must be >= 0, window_s and learn_s > 0"),
    ({"refractory_s": -0.01}, r"refractory_s must be >= 0, window_s and learn_s > 0"),
    ({"relearn_s": 0.0}, r"relearn_s must be > 0 or None, got 0.0"),
    ({"order": 0}, r"order and rr_history must be >= 1"),
    ({"rr_history": 0}, r"order and rr_history must be >= 1"),
])
def test_bad_parameters_name_the_problem(kwargs, message):
    with pytest.raises(ValueError, match=message):
        QRSDetector(**kwargs)


def test_edge_parameters_are_accepted():
    det = QRSDetector(fs=FS, refractory_s=0.0, band_hz=(0.5, 49.0), order=1, rr_history=1,
                      relearn_s=0.01)
    assert det.learning and det.threshold == float("inf")
    assert det.fs == FS and det.band_hz == (0.5, 49.0) and det.refractory_s == 0.0
    slow = QRSDetector(fs=0.5, band_hz=(0.05, 0.2), learn_s=10.0)  # any fs > 0, also below 1 Hz
    assert slow.fs == 0.5 and slow.learning


def test_a_learning_window_of_one_sample_never_ends():
    """learn_s * fs rounds to 1: a window of one sample is flat (max == median), so
    learning restarts with every sample and nothing is ever detected."""
    x = ecg(0.5 + 0.8 * np.arange(6), 4.0)
    det = QRSDetector(fs=FS, learn_s=0.01)
    tr = run(det, x)
    assert tr["learning"].all() and not tr["hit"].any()
    assert (det.spki, det.npki, det.threshold) == (0.0, 0.0, float("inf"))


# ---------------------------------------------------------------------------- match_beats
def test_match_beats_by_hand():
    m = match_beats([1.0, 2.0, 3.0, 4.0], [0.1, 1.02, 2.5, 3.01, 3.05, 4.1], 0.15)
    assert (m["n_true"], m["n_detected"], m["tp"], m["fn"], m["fp"]) == (4, 6, 3, 1, 3)
    assert m["sensitivity"] == 0.75 and m["ppv"] == 0.5
    np.testing.assert_allclose(m["latencies_s"], [0.02, 0.01, 0.1], rtol=1e-12)
    assert m["matched"] == [(1.0, 1.02), (3.0, 3.01), (4.0, 4.1)]
    # the tolerance is inclusive; a detection matches one beat only, the closer one first
    m = match_beats([1.0, 1.2], [1.1], 0.1)
    assert m["tp"] == 1 and m["matched"] == [(1.0, 1.1)]
    m = match_beats([1.0], [0.9, 1.1], 0.1)
    assert m["tp"] == 1 and m["fp"] == 1
    m = match_beats([1.0], [0.95, 1.01], 0.1)  # the closer one, not the first
    assert m["matched"] == [(1.0, 1.01)]
    m = match_beats([1.0], [1.0, 2.0], 0.0, window=(0.5, 2.0))  # an unmatched detection on the bound
    assert (m["n_detected"], m["fp"]) == (2, 1)
    m = match_beats([1.0], [0.5, 1.0], 0.0, window=(0.5, 2.0))
    assert (m["n_detected"], m["fp"]) == (2, 1)
    m = match_beats([1.0], [0.85], 0.1)
    assert (m["tp"], m["fn"], m["fp"]) == (0, 1, 1)
    # unsorted inputs are sorted first
    m = match_beats([3.0, 1.0, 2.0], [2.01, 3.02, 1.0], 0.05)
    np.testing.assert_allclose(m["latencies_s"], [0.0, 0.01, 0.02], atol=1e-12)
    # window: beats outside are not counted; their late detections neither
    m = match_beats([1.0, 2.0, 3.0], [0.1, 1.12, 2.01, 2.6], 0.15, window=(1.1, 3.5))
    assert (m["n_true"], m["n_detected"], m["tp"], m["fn"], m["fp"]) == (2, 2, 1, 1, 1)
    m = match_beats([1.0, 2.0], [1.0, 2.0], 0.0, window=(1.0, 2.0))  # window bounds inclusive
    assert (m["n_true"], m["tp"]) == (2, 2)
    # no window: every time counts, negative ones too (a record's clock may start below 0)
    m = match_beats([-1.0, 1.0], [-0.99, 1.0], 0.05)
    assert (m["n_true"], m["n_detected"], m["tp"], m["fn"], m["fp"]) == (2, 2, 2, 0, 0)
    # a detection taken by a later beat (index >= 1) is not taken again by the next one
    m = match_beats([0.0, 1.0, 1.1], [1.05], 0.1)
    assert m["matched"] == [(1.0, 1.05)] and (m["tp"], m["fn"]) == (1, 2)
    # inside the window but matched to a beat before it (index >= 1): not counted
    m = match_beats([0.0, 1.0], [1.05], 0.1, window=(1.02, 3.0))
    assert (m["n_true"], m["n_detected"], m["tp"], m["fp"]) == (0, 0, 0, 0)
    empty = match_beats([], [], 0.1)
    assert np.isnan(empty["sensitivity"]) and np.isnan(empty["ppv"]) and empty["latencies_s"].size == 0
    with pytest.raises(ValueError, match="tolerance_s must be >= 0, got -0.1"):
        match_beats([1.0], [1.0], -0.1)
