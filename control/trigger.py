"""Causal, real-time QRS detection on the controller's ECG samples (Pan-Tompkins style).

The controller triggers each balloon pulse on the heartbeat, so it needs to know, on the
tick itself, that a QRS complex has just started. `QRSDetector.update` takes one ECG
sample per controller tick and returns True exactly once per detected beat. The pipeline
follows Pan and Tompkins, *A Real-Time QRS Detection Algorithm*, IEEE TBME 32(3), 1985:

1. band-pass (Butterworth, 5-15 Hz by default): removes baseline wander, the broad P and
   T waves and high-frequency noise, and keeps the steep QRS slopes;
2. derivative (first difference): slope information;
3. squaring: makes every sample positive and emphasises the large QRS slopes;
4. moving-window integration (150 ms): one smooth energy lobe per QRS complex;
5. adaptive threshold on the integrated signal, with signal and noise peak levels
   SPKI/NPKI and threshold = NPKI + 0.25 (SPKI - NPKI), a refractory period and a
   search-back for missed beats.

Differences from the 1985 paper, and why:

* **Detection on the rising edge.** The paper classifies the *peaks* of the integrated
  signal, which come about half a window (75 ms) after the QRS. A trigger has to be
  early, so a beat is detected on the tick the integrated signal crosses the threshold
  upwards. The peak that follows is still found, and it is what updates SPKI, as in the
  paper. At 100 Hz this gives a latency of 27-37 ms after the R peak on the phantom's
  clean ECG, at most 40 ms with 0.1 mV of noise (benchmarks/qrs_detector.py).
* **100 Hz, not 200 Hz.** The controller runs at 100 Hz, so the filters are designed for
  `fs` with scipy instead of the paper's integer filters for 200 Hz. The derivative is a
  first difference: half a sample of delay, against the two samples of the five-point
  derivative, and it is accurate to 4 % up to the 15 Hz band edge at 100 Hz.
* **Learning phase.** The paper's learning phase is kept: for the first `learn_s`
  seconds the detector only watches. At its end SPKI is initialised to the largest value
  of the integrated signal in the window (a QRS, provided the window holds at least one
  beat: `learn_s` must exceed the longest expected RR interval) and NPKI to its median
  (the QRS lobes cover well under half of the samples, so the median is the noise level).
  No beat is reported before the learning phase ends. If the window held no signal at all
  (a flat line), learning starts again.
* **Search-back without a trigger.** If no beat was found for 1.66 RR, the largest noise
  peak since the last beat is taken as a missed QRS when it exceeds half the threshold,
  as in the paper. It updates SPKI (so the threshold follows a falling QRS amplitude),
  but update() does not return True for it: it is several hundred ms old, too late to
  trigger on.
* **Re-learning.** If not even the search-back finds a beat for `relearn_s` (5 s), e.g.
  because the QRS amplitude fell below about a third at once (its energy below half the
  threshold), or because an artifact in the learning window set SPKI far too high, the
  thresholds are learnt again from the next `learn_s` of signal. The paper has no such
  rule; without it such a detector would stay blind for ever.
* **No T-wave slope test.** The 5-15 Hz band and the 250 ms refractory period are enough
  to reject the phantom's T waves; the paper's slope comparison is omitted.

The band-pass filter is applied with a hand-written transposed direct-form II update on
Python floats: benchmarks/qrs_detector.py measures it at 0.4 us per sample against 4.3 us
for scipy.signal.lfilter called per sample with zi (its array handling dominates), and the
whole update() at about 1.1 us mean, 1.7 us p99.
"""
from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from statistics import median
from typing import Any

import numpy as np

# Pan & Tompkins (1985): running estimates are updated with 1/8 of a new peak (1/4 of a
# search-back peak) and the threshold sits a quarter of the way from noise to signal.
_PEAK_WEIGHT = 0.125
_SEARCHBACK_WEIGHT = 0.25
_THRESHOLD_FRACTION = 0.25
# A beat missing for this many RR intervals triggers the search-back (P&T's RR missed limit).
_RR_MISSED = 1.66
_INF = float("inf")


class QRSDetector:
    """Sample-by-sample QRS detector; one `update` call per ECG sample.

    Parameters
    ----------
    fs: sampling rate [Hz] (the controller rate).
    refractory_s: after a detection, no new beat is reported for this long [s].
    band_hz: band-pass corner frequencies [Hz]; the upper one must be below fs/2.
    window_s: length of the moving-window integrator [s] (about one QRS width).
    learn_s: length of the learning phase [s]; must exceed the longest RR interval.
    order: Butterworth order of the band-pass prototype (the filter has order 2*order).
        Order 1 detects about 10 ms earlier but passes more noise above 15 Hz, which the
        derivative amplifies; order 2 gives a 1.2-1.5x better QRS-to-noise ratio.
    rr_history: number of recent RR intervals used for `rr_s`.
    rr_trend: extrapolate the trend of the intervals to the next beat (see `rr_s`).
    relearn_s: with no beat at all (trigger or search-back) for this long [s], the
        detector learns its thresholds again (None: never). It must exceed 1.66 times the
        longest RR interval, so that the search-back has had its chance first.

    Read-only attributes for logging: `spki`, `npki` and `threshold` (integrated-signal
    units, mV^2 per sample), `n_detections`, `n_searchback` (missed beats found late)
    and `n_relearn`.
    """

    def __init__(self, fs: float = 100.0, refractory_s: float = 0.25,
                 band_hz: Sequence[float] = (5.0, 15.0), window_s: float = 0.15,
                 learn_s: float = 2.0, *, order: int = 2, rr_history: int = 8,
                 relearn_s: float | None = 5.0, rr_trend: bool = True) -> None:
        lo, hi = (float(f) for f in band_hz)
        if not fs > 0.0:
            raise ValueError(f"fs must be > 0, got {fs}")
        if not 0.0 < lo < hi < fs / 2.0:
            raise ValueError(f"band_hz must satisfy 0 < low < high < fs/2 = {fs / 2}, "
                             f"got {band_hz}")
        if not refractory_s >= 0.0 or not window_s > 0.0 or not learn_s > 0.0:
            raise ValueError("refractory_s must be >= 0, window_s and learn_s > 0")
        if relearn_s is not None and not relearn_s > 0.0:
            raise ValueError(f"relearn_s must be > 0 or None, got {relearn_s}")
        if order < 1 or rr_history < 1:
            raise ValueError("order and rr_history must be >= 1")
        self.fs = float(fs)
        self.refractory_s = float(refractory_s)
        self.band_hz = (lo, hi)
        self.window_s = float(window_s)
        self.learn_s = float(learn_s)
        self.order = int(order)
        self.relearn_s = relearn_s
        from .design import butter_bandpass

        b, a = butter_bandpass(self.order, (lo, hi), self.fs)
        # Plain Python floats: arithmetic on numpy scalars is several times slower.
        self._b = [float(v / a[0]) for v in b]
        self._a = [float(v / a[0]) for v in a]
        self._n_win = max(1, round(window_s * fs))
        self._n_refractory = round(refractory_s * fs)
        self._n_learn = max(1, round(learn_s * fs))
        self._n_relearn = round(relearn_s * fs) if relearn_s is not None else None
        self._rr_history = int(rr_history)
        self._rr_trend = bool(rr_trend)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget everything: filter states, thresholds, beat history; learn again."""
        self._n = -1  # index of the current sample
        self._x_last = 0.0  # last finite input sample
        self._z = [0.0] * (len(self._a) - 1)  # band-pass state (transposed DF-II)
        self._x_prev = 0.0  # band-passed sample before, for the derivative
        self._ring = [0.0] * self._n_win  # squared derivative, last window
        self._ring_i = 0
        self._y1 = 0.0  # integrated signal one and two samples back
        self._y2 = 0.0
        self.spki = 0.0
        self.npki = 0.0
        self._rr: deque[float] = deque(maxlen=self._rr_history)
        self._rr_est: float | None = None
        self.n_detections = 0
        self.n_searchback = 0
        self.n_relearn = 0
        self._start_learning()

    def _start_learning(self) -> None:
        """Enter the learning phase; the filters and the RR history are kept."""
        self._learning: list[float] | None = []  # integrated samples of the learning phase
        self.threshold = float("inf")
        self._last_beat_n: int | None = None  # refractory and search-back are timed from it
        self._last_found_n = 0  # last trigger or search-back beat, for the re-learning
        self._last_trigger_t: float | None = None  # interpolated crossing of the last trigger
        self._in_qrs = False  # between a trigger and the end of its lobe
        self._qrs_peak = 0.0
        self._cand_peak = 0.0  # largest noise peak since the last beat (search-back)
        self._cand_n = -1

    @property
    def rr_s(self) -> float | None:
        """Beat period [s] from recent detections, None until two consecutive triggers.

        The median of the last `rr_history` RR intervals rejects a missed or an extra
        beat. The RR intervals come from linearly interpolated threshold crossings, so
        they are not quantised to the 1/fs tick. A median lags a changing rate by half
        its window; with `rr_trend`, when the last four intervals are in order (a rate
        that rises or falls), a Theil-Sen line through the intervals (the median of the
        pairwise slopes, robust to a missed or extra beat) is extrapolated to the next.
        """
        return self._rr_est

    @property
    def learning(self) -> bool:
        """True while the detector is in a learning phase (no detections)."""
        return self._learning is not None

    # ------------------------------------------------------------------ update
    def update(self, ecg_mV: float) -> bool:
        """Feed one ECG sample [mV]; True exactly on the tick a QRS complex is detected."""
        self._n += 1
        n = self._n
        x = float(ecg_mV)
        # A non-finite sample (a dropout) would poison the filter states for good: hold
        # the last good sample instead. The chained comparison is false for nan and inf.
        if not -_INF < x < _INF:
            x = self._x_last
        self._x_last = x
        # 1. Band-pass, transposed direct-form II.
        b, a, z = self._b, self._a, self._z
        f = b[0] * x + z[0]
        last = len(z) - 1
        for i in range(last):
            z[i] = b[i + 1] * x - a[i + 1] * f + z[i + 1]
        z[last] = b[last + 1] * x - a[last + 1] * f
        # 2.-4. Derivative, squaring, moving-window integration. Summing the whole window
        # (15 samples) each time is as cheap as a running sum and cannot drift.
        d = f - self._x_prev
        self._x_prev = f
        ring = self._ring
        ring[self._ring_i] = d * d
        self._ring_i = (self._ring_i + 1) % self._n_win
        y = sum(ring) / self._n_win
        y1, y2 = self._y1, self._y2
        self._y1, self._y2 = y, y1

        if self._learning is not None:
            self._learn(y)
            return False
        if self._n_relearn is not None and n - self._last_found_n > self._n_relearn:
            # Nothing found for relearn_s, not even by the search-back: the thresholds
            # no longer fit the signal (e.g. the QRS amplitude fell below a third).
            self.n_relearn += 1
            self._start_learning()
            self._learn(y)
            return False

        # A local maximum of the integrated signal at the previous sample.
        is_peak = y1 > y and y1 >= y2
        since = n - self._last_beat_n if self._last_beat_n is not None else None
        in_refractory = since is not None and since <= self._n_refractory

        if self._in_qrs:
            # The lobe of the detected QRS: its peak updates SPKI once it is over, i.e.
            # when the signal has fallen to half its peak (P&T) or the refractory ends.
            if y1 > self._qrs_peak:
                self._qrs_peak = y1
            if y < 0.5 * self._qrs_peak or not in_refractory:
                self.spki = _PEAK_WEIGHT * self._qrs_peak + (1.0 - _PEAK_WEIGHT) * self.spki
                self._set_threshold()
                self._in_qrs = False
            return False

        if not in_refractory and y > self.threshold >= y1:
            self._trigger(y, y1)
            return True

        if is_peak and not in_refractory:
            # A peak that did not cross the threshold on its rising edge: noise.
            self.npki = _PEAK_WEIGHT * y1 + (1.0 - _PEAK_WEIGHT) * self.npki
            self._set_threshold()
            if y1 > self._cand_peak:
                self._cand_peak, self._cand_n = y1, n - 1
        if (self._rr_est is not None and since is not None
                and since > _RR_MISSED * self._rr_est * self.fs):
            self._search_back()
        return False

    # ------------------------------------------------------------------ helpers
    def _learn(self, y: float) -> None:
        """Collect the learning window; at its end initialise SPKI, NPKI and the threshold."""
        learning = self._learning
        assert learning is not None
        learning.append(y)
        if len(learning) < self._n_learn:
            return
        spki, npki = max(learning), median(learning)
        if spki <= npki:  # nothing but a flat line so far: keep learning
            learning.clear()
            return
        self.spki, self.npki = spki, npki
        self._set_threshold()
        self._learning = None
        self._last_found_n = self._n

    def _set_threshold(self) -> None:
        self.threshold = self.npki + _THRESHOLD_FRACTION * (self.spki - self.npki)

    def _trigger(self, y: float, y1: float) -> None:
        """Record a detection at the current sample (rising-edge threshold crossing)."""
        n = self._n
        # Crossing time interpolated between the two samples: an RR estimate finer than
        # the tick. (The trigger itself happens on the tick, of course.)
        t_cross = (n - (y - self.threshold) / (y - y1)) / self.fs
        if self._last_trigger_t is not None:
            self._rr.append(t_cross - self._last_trigger_t)
            self._rr_est = median(self._rr)
            rr = list(self._rr)
            steps = [b - a for a, b in zip(rr[-4:], rr[-3:])]
            if self._rr_trend and len(steps) == 3 and (min(steps) > 0 or max(steps) < 0):
                # A trend (the last four intervals in order): a Theil-Sen line (the median
                # of all pairwise slopes, through the median residual), extrapolated to
                # the next interval. Jitter alone rarely orders four intervals.
                m = len(rr)
                slope = median([(rr[j] - rr[i]) / (j - i) for i in range(m) for j in range(i + 1, m)])
                self._rr_est = median([v - slope * i for i, v in enumerate(rr)]) + slope * m
        self._last_trigger_t = t_cross
        self._last_beat_n = self._last_found_n = n
        self._in_qrs = True
        self._qrs_peak = y
        self._cand_peak, self._cand_n = 0.0, -1
        self.n_detections += 1

    def _search_back(self) -> None:
        """No beat for 1.66 RR: accept the largest noise peak since as a missed QRS."""
        if self._cand_n >= 0 and self._cand_peak > 0.5 * self.threshold:
            self.spki = (_SEARCHBACK_WEIGHT * self._cand_peak
                         + (1.0 - _SEARCHBACK_WEIGHT) * self.spki)
            self._set_threshold()
            self._last_beat_n = self._last_found_n = self._cand_n
            self.n_searchback += 1
        else:
            # Nothing to find: restart the wait from now so that the search is not
            # repeated every tick.
            self._last_beat_n = self._n
        # The next trigger's RR interval would span the missed beat: do not record it.
        self._last_trigger_t = None
        self._cand_peak, self._cand_n = 0.0, -1


def match_beats(true_times: Sequence[float] | np.ndarray,
                detected_times: Sequence[float] | np.ndarray, tolerance_s: float,
                window: tuple[float, float] | None = None) -> dict[str, Any]:
    """Match detections to true beats one to one, each within `tolerance_s` of its beat.

    Each true beat, in time order, takes the closest still unmatched detection within the
    tolerance. With `window = (start, stop)` only true beats inside it are counted, and a
    detection counts if it matched a counted beat or, unmatched, lies inside the window.
    Matching still uses all beats and detections, so a beat just before `start` that is
    detected just after it is neither a miss nor a false detection (a learning phase or the
    end of a record does not distort the figures).

    Returns a dict with `n_true`, `n_detected`, `tp`, `fn`, `fp`; `sensitivity` =
    tp/n_true and `ppv` = tp/n_detected (nan when the denominator is 0); `latencies_s`,
    detected - true for each matched beat in true-beat order (array); `matched`, the list
    of (true_time, detected_time) pairs.
    """
    if not tolerance_s >= 0.0:
        raise ValueError(f"tolerance_s must be >= 0, got {tolerance_s}")
    true = np.sort(np.asarray(true_times, dtype=float).ravel())
    det = np.sort(np.asarray(detected_times, dtype=float).ravel())
    lo_w, hi_w = window if window is not None else (-np.inf, np.inf)
    partner = np.full(det.size, -1)  # index of the true beat each detection matched
    for i, t in enumerate(true):
        lo = int(np.searchsorted(det, t - tolerance_s, side="left"))
        hi = int(np.searchsorted(det, t + tolerance_s, side="right"))
        free = [j for j in range(lo, hi) if partner[j] < 0]
        if free:
            partner[min(free, key=lambda j: abs(det[j] - t))] = i
    counted_true = (true >= lo_w) & (true <= hi_w)
    in_window = (det >= lo_w) & (det <= hi_w)
    matched_counted = np.array([p >= 0 and counted_true[p] for p in partner], dtype=bool)
    counted_det = matched_counted | ((partner < 0) & in_window)
    matched = sorted((float(true[p]), float(det[j])) for j, p in enumerate(partner)
                     if matched_counted[j])
    tp, n_true, n_det = len(matched), int(counted_true.sum()), int(counted_det.sum())
    nan = float("nan")
    return {
        "n_true": n_true,
        "n_detected": n_det,
        "tp": tp,
        "fn": n_true - tp,
        "fp": n_det - tp,
        "sensitivity": tp / n_true if n_true else nan,
        "ppv": tp / n_det if n_det else nan,
        "latencies_s": np.array([d - t for t, d in matched]),
        "matched": matched,
    }
