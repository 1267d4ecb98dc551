"""Clinical ICP waveform metrics: pure functions of sampled pressure and beat times.

Definitions (what the summary's ``icp.amp_mmHg``, ``icp.p2_p1`` and ``icp.rap`` mean):

- **AMP** (Czosnyka and Pickard 2004): the amplitude of the fundamental (first-harmonic)
  component of the pulse. Per beat [a, b), with T = b - a, it is
  ``2/T * |integral of p(t) exp(-2 pi i (t - a)/T) dt|``, the Fourier coefficient at the
  beat's own rate (a sine of amplitude a at that rate gives a). Unlike peak-to-peak, a
  narrow spike adds little to it.
- **P2/P1**: the heights above the beat's foot of the tidal (P2) and percussion (P1)
  peaks. The foot is the lowest sample in the first 60 % of the beat (a beat starts at
  its R peak; the ICP upstroke follows it). After the foot, the candidates are, in time
  order, the local maxima and the shoulders, where the slope comes back towards zero
  without changing sign (less than `shoulder` of the steepest upstroke, in absolute
  value) and has a local extremum: a rising shoulder before a peak, a falling one after;
  a candidate less than `min_height` (10 %) of the beat's rise above the foot is a ripple.
  P1 is the first candidate, P2 the second, so a P1 that is only a notch on the upstroke
  of a dominant P2 is still found. A beat with fewer than two candidates has no ratio.
- **RAP** (Czosnyka and Pickard 2004): the correlation coefficient between AMP and mean
  ICP over consecutive windows (about 40 windows of 6-10 s); it needs a record at least
  that long.
- **Mean against rest**: the mean over a window relative to the mean over the rest period
  just before it, so a slow drift of the baseline does not count as a rise.
"""
from __future__ import annotations

import numpy as np


def _span(time: np.ndarray, start: float, end: float) -> slice:
    """The samples of a sorted time vector in [start, end)."""
    return slice(int(np.searchsorted(time, start, "left")), int(np.searchsorted(time, end, "left")))


def _at(time: np.ndarray, p: np.ndarray, x: float, i: int) -> float:
    """p linearly interpolated at x, where i = searchsorted(time, x) (held beyond the ends)."""
    if i <= 0:
        return float(p[0])
    if i >= time.size:
        return float(p[-1])
    w = (x - time[i - 1]) / (time[i] - time[i - 1])
    return float(p[i - 1] + w * (p[i] - p[i - 1]))


def first_harmonic_amplitude(time: np.ndarray, p: np.ndarray, start: float, end: float) -> float:
    """AMP of the samples of p in [start, end) (time sorted): the amplitude of the Fourier
    component at the frequency 1/(end - start), by the trapezoidal rule on the sample times."""
    time, p = np.asarray(time, float), np.asarray(p, float)
    if not end > start:
        raise ValueError(f"beat end {end} is not after its start {start}")
    s = _span(time, start, end)
    if s.stop - s.start < 4:
        return float("nan")
    # The beat's ends are interpolated, so the rule covers exactly one period.
    t = np.concatenate(([start], time[s], [end]))
    x = np.concatenate(([_at(time, p, start, s.start)], p[s], [_at(time, p, end, s.stop)]))
    z = x * np.exp(-2j * np.pi * (t - start) / (end - start))
    integral = np.sum(0.5 * (z[1:] + z[:-1]) * np.diff(t))
    return float(2.0 * abs(integral) / (end - start))


def beat_amplitudes(time: np.ndarray, p: np.ndarray, beats: np.ndarray) -> np.ndarray:
    """AMP of every beat [beats[k], beats[k+1])."""
    beats = np.asarray(beats, float)
    return np.array([first_harmonic_amplitude(time, p, a, b) for a, b in zip(beats[:-1], beats[1:])])


def _candidates(seg: np.ndarray, shoulder: float) -> np.ndarray:
    """Indices of local maxima and shoulders of seg (see the module docstring)."""
    d = np.diff(seg)  # slope between samples i and i+1
    if d.size < 3:
        return np.empty(0, dtype=int)
    i = np.arange(1, d.size)
    peaks = i[(d[i - 1] > 0) & (d[i] <= 0)]
    steep = max(float(d.max()), 0.0)
    j = np.arange(1, d.size - 1)
    slow = np.abs(d[j]) < shoulder * steep
    rising = j[(d[j] > 0) & (d[j] < d[j - 1]) & (d[j] <= d[j + 1]) & slow]
    falling = j[(d[j] < 0) & (d[j] > d[j - 1]) & (d[j] >= d[j + 1]) & slow]
    return np.unique(np.concatenate((peaks, rising, falling)))


def p1_p2(p: np.ndarray, shoulder: float = 0.25, min_height: float = 0.1) -> tuple[int, int, int] | None:
    """(foot, P1, P2) sample indices of one beat's samples (which start at its R peak),
    or None when the beat has fewer than two candidates after its foot. Candidates lower
    than min_height of the beat's rise above its foot are ripples, not waves."""
    p = np.asarray(p, float)
    if p.size < 8:
        return None
    foot = int(np.argmin(p[: max(2, int(0.6 * p.size))]))
    seg = p[foot:]
    c = _candidates(seg, shoulder)
    c = c[(c > 0) & (seg[c] - seg[0] >= min_height * (seg.max() - seg[0]))]
    if c.size < 2:
        return None
    return foot, foot + int(c[0]), foot + int(c[1])


def p2_p1_waves(p: np.ndarray, shoulder: float = 0.25) -> tuple[float, int, int]:
    """(P2/P1, P1 index, P2 index) of one beat's samples: heights above the foot;
    (nan, -1, -1) when P1 or P2 is not found."""
    p = np.asarray(p, float)
    found = p1_p2(p, shoulder)
    if found is None:
        return float("nan"), -1, -1
    foot, i1, i2 = found
    h1 = p[i1] - p[foot]
    return (float((p[i2] - p[foot]) / h1) if h1 > 0 else float("nan")), i1, i2


def p2_p1_ratio(p: np.ndarray, shoulder: float = 0.25) -> float:
    """P2/P1 of one beat: heights above the foot; nan when P1 or P2 is not found."""
    return p2_p1_waves(p, shoulder)[0]


def beat_p2_p1(time: np.ndarray, p: np.ndarray, beats: np.ndarray) -> np.ndarray:
    """P2/P1 of every beat [beats[k], beats[k+1]) (nan where it is not found)."""
    time, p = np.asarray(time, float), np.asarray(p, float)
    return np.array([p2_p1_ratio(p[_span(time, a, b)]) for a, b in zip(beats[:-1], beats[1:])],
                    dtype=float)


def beat_waves(time: np.ndarray, p: np.ndarray, start: float, end: float) -> tuple[float, float, float, float]:
    """(AMP, P2/P1, P1 time, P2 time) of the beat [start, end); the times are seconds
    after `start`, nan where the wave is not found."""
    time, p = np.asarray(time, float), np.asarray(p, float)
    s = _span(time, start, end)
    ratio, i1, i2 = p2_p1_waves(p[s])
    t1, t2 = ((float(time[s.start + i1] - start), float(time[s.start + i2] - start))
              if i1 >= 0 else (float("nan"), float("nan")))
    return first_harmonic_amplitude(time, p, start, end), ratio, t1, t2


def rap(time: np.ndarray, p: np.ndarray, beats: np.ndarray, window_s: float = 6.0,
        n_windows: int = 40, amps: np.ndarray | None = None) -> float | None:
    """RAP: correlation of AMP and mean ICP over the last n_windows consecutive windows of
    window_s seconds (AMP of a window: the mean AMP of the beats that start in it). None
    when the record holds fewer windows with beats, or AMP or mean does not vary. `amps`:
    the beats' AMP, when the caller has it already."""
    beats = np.asarray(beats, float)
    amps = beat_amplitudes(time, p, beats) if amps is None else amps
    return rap_of_beats(time, p, beats[:-1], amps, window_s, n_windows)


def rap_of_beats(time: np.ndarray, p: np.ndarray, starts: np.ndarray, amps: np.ndarray,
                 window_s: float = 6.0, n_windows: int = 40) -> float | None:
    """`rap` from the beats' start times and their AMP (a per-beat table)."""
    if window_s <= 0 or n_windows < 3:
        raise ValueError(f"RAP needs window_s > 0 and n_windows >= 3, got {window_s}, {n_windows}")
    time, p = np.asarray(time, float), np.asarray(p, float)
    starts, amps = np.asarray(starts, float), np.asarray(amps, float)
    if time.size < 2:
        return None
    edges = np.arange(time[0], time[-1] + 1e-12, window_s)
    amp_w, mean_w = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        k = (starts >= a) & (starts < b) & np.isfinite(amps)
        m = _span(time, a, b)
        if k.any() and m.stop > m.start:
            amp_w.append(amps[k].mean())
            mean_w.append(p[m].mean())
    if len(amp_w) < n_windows:
        return None
    a, m = np.array(amp_w[-n_windows:]), np.array(mean_w[-n_windows:])
    if np.std(a) == 0 or np.std(m) == 0:
        return None
    return float(np.corrcoef(a, m)[0, 1])


def rest_mean(time: np.ndarray, p: np.ndarray, start: float, rest_s: float) -> float:
    """Mean of p over the rest period [start - rest_s, start) just before a window."""
    time, p = np.asarray(time, float), np.asarray(p, float)
    m = _span(time, start - rest_s, start)
    if m.stop <= m.start:
        raise ValueError(f"no samples in the rest period [{start - rest_s}, {start}) s")
    return float(p[m].mean())


def mean_rise_vs_rest_pct(time: np.ndarray, p: np.ndarray, start: float, end: float,
                          rest_s: float) -> float:
    """Rise of the mean of p over [start, end) above the rest mean just before it, in %."""
    time, p = np.asarray(time, float), np.asarray(p, float)
    m = _span(time, start, end)
    if m.stop <= m.start:
        raise ValueError(f"no samples in the window [{start}, {end}) s")
    rest = rest_mean(time, p, start, rest_s)
    return float(100.0 * (p[m].mean() - rest) / rest)


def waveform_summary(time: np.ndarray, p: np.ndarray, beats: np.ndarray) -> dict:
    """The summary's waveform fields of the beats [beats[k], beats[k+1]): see
    `waveform_fields`."""
    beats = np.asarray(beats, float)
    if beats.size < 2:
        return {}
    return waveform_fields(time, p, beats[:-1], beat_amplitudes(time, p, beats),
                           beat_p2_p1(time, p, beats))


def waveform_fields(time: np.ndarray, p: np.ndarray, starts: np.ndarray, amps: np.ndarray,
                    ratios: np.ndarray) -> dict:
    """The summary's waveform fields from a per-beat table (start times, AMP, P2/P1):
    `amp_mmHg` the mean AMP over beats, `p2_p1` the median P2/P1 over the beats where it
    is found (None if none), and `rap` where the record is long enough."""
    amps, ratios = np.asarray(amps, float), np.asarray(ratios, float)
    if amps.size == 0:
        return {}
    out: dict = {"amp_mmHg": float(np.nanmean(amps)) if np.isfinite(amps).any() else None,
                 "p2_p1": float(np.nanmedian(ratios)) if np.isfinite(ratios).any() else None}
    r = rap_of_beats(time, p, starts, amps)
    if r is not None:
        out["rap"] = r
    return out
