"""Learning over heart rates: a schedule of stages, each at a rate the loop sets.

The phantom's heart rate is an input (role `heart_rate`); in a schedule the learning
controller drives it, as an experimenter sets a phantom's rate. Each stage of
`icpwb.learning.schedule` is one rate, constant or a ramp, and runs these passes:

  1. baseline: the motor parked at the baseline; after the memory and the RR estimate
     have settled, `baseline_periods` beats (a ramp: the whole ramp) give the stage's
     resting mean and peak-to-peak ICP, against which its J and its figures are taken;
  2. learning (`iterations` > 0): Algorithm 1's iterations at this rate, told to the
     learner with the heart rate of the beats each J was scored on;
  3. contextual: theta = learner.recommend(heart rate), at a constant rate once, on a
     ramp at every beat from the beat before; after settling, `final_periods` beats (a
     ramp: the whole ramp) are scored;
  4. fixed: the same with theta*_1, the best point of the first stage that learns (what
     a non-contextual learner trained there would use), so the value of the context is
     visible beside it.

Between stages and passes the rate moves to the next one at `rate_slew_bpm_per_s`: a
rate that jumps by 30 BPM within a beat leaves the RR estimate (a median over beats)
and the memory a beat behind, and the preview then starts a pulse that does not come.
A pass settles only once the rate is there. A stage with `iterations: 0` is an
evaluated (unseen) rate: scored without learning, or after at most 5 `extra_iterations`
there. Every scored beat goes to /learning/evaluation (`EvaluationRow`); the summary's
`learning.evaluation` has an entry per stage, computed from those rows by
`evaluation_entries` (which `icpwb report` uses on the file too).
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np
from pydantic import Field, model_validator

from icpwb.cosim.plugins import BeatView, LearnableController, Learner, ResultSink
from icpwb.cosim.config.scenario import Count, Finite, Strict

from .cost import amplification, mean_rise_pct
from .io import NAN, col, columns
from .loop import Iteration, LearningController

PASSES = ("baseline", "contextual", "fixed")


class Stage(Strict):
    label: str = Field(min_length=1)
    heart_rate_bpm: Finite | tuple[Finite, Finite] = Field(
        description="a constant rate, or [from, to] for a ramp over ramp_s")
    iterations: Count = Field(0, ge=0, description="learning iterations at this rate (0: evaluate only)")
    extra_iterations: Count = Field(0, ge=0, le=5, description="an evaluated (not trained) "
                                    "rate's few iterations before it is scored")
    ramp_s: Finite = Field(20.0, gt=0.0)

    @model_validator(mode="after")
    def _rates(self):
        for r in self.rates:
            if not 20.0 <= r <= 250.0:
                raise ValueError(f"heart_rate_bpm: {r} is outside 20..250 BPM")
        if self.extra_iterations and (self.iterations or self.is_ramp):
            raise ValueError("extra_iterations: only for an evaluated constant rate (iterations: 0)")
        return self

    @property
    def learns(self) -> int:
        """Iterations run at this stage, training or extra."""
        return self.iterations + self.extra_iterations

    @property
    def rates(self) -> tuple[float, float]:
        r = self.heart_rate_bpm
        return (float(r), float(r)) if isinstance(r, (int, float)) else (float(r[0]), float(r[1]))

    @property
    def is_ramp(self) -> bool:
        return self.rates[0] != self.rates[1]


@dataclass
class EvaluationRow:
    PATH: ClassVar[str] = "learning/evaluation"
    stage: int = col("1")
    kind: int = col("1")  # index into PASSES
    start_s: float = col("s")
    end_s: float = col("s")
    heart_rate_bpm: float = col("1/min")  # of the beat, from its RR interval
    mean_mmHg: float = col("mmHg")
    p2p_mmHg: float = col("mmHg")
    delay_s: float = col("s")
    magnitude_mm: float = col("mm")


def evaluation_entries(rows: EvaluationRow, stages: Sequence[dict]) -> list[dict]:
    """One entry per stage with a baseline and a contextual pass: its label, measured
    heart-rate range, whether it was trained, amplification and worst mean rise of the
    contextual pass, and the same for theta*_1 (`non_contextual_*`). `rows` holds
    arrays (as read from the file) or lists; `stages` their label and iterations."""
    stage, kind = np.asarray(rows.stage, int), np.asarray(rows.kind, int)
    out = []
    for i, st in enumerate(stages):
        base = (stage == i) & (kind == 0)
        ctx = (stage == i) & (kind == 1)
        if not base.any() or not ctx.any():
            continue
        b_amp = float(np.mean(np.asarray(rows.p2p_mmHg)[base]))
        b_mean = float(np.mean(np.asarray(rows.mean_mmHg)[base]))

        def score(sel):
            amp = amplification(np.mean(np.asarray(rows.p2p_mmHg)[sel]), b_amp)
            rise = mean_rise_pct(np.max(np.asarray(rows.mean_mmHg)[sel]), b_mean)
            return amp, rise

        hr = np.asarray(rows.heart_rate_bpm)[ctx]
        amp, rise = score(ctx)
        delays, mags = np.asarray(rows.delay_s)[ctx], np.asarray(rows.magnitude_mm)[ctx]
        entry = {"label": st["label"], "heart_rate_bpm": [float(hr.min()), float(hr.max())],
                 "trained": st["iterations"] > 0,
                 "extra_iterations": st.get("extra_iterations", 0), "amplification": amp,
                 "max_mean_increase_pct": rise, "beats": int(ctx.sum()),
                 "delay_s": [float(delays.min()), float(delays.max())],
                 "magnitude_mm": [float(mags.min()), float(mags.max())]}
        fixed = (stage == i) & (kind == 2)
        if fixed.any():
            f_amp, f_rise = score(fixed)
            entry |= {"non_contextual_amplification": f_amp,
                      "non_contextual_max_mean_increase_pct": f_rise}
        out.append(entry)
    return out


@dataclass
class _Pass:
    kind: int
    stage: Stage
    settle: int = 0
    t0: float = NAN  # scoring started (the ramp's clock)
    scored: int = 0


class ScheduledLearningController(LearningController):
    """Algorithm 1 over a schedule of heart rates, driving `rate_channel` too."""

    def __init__(self, tracking: LearnableController, options, make_learner: Callable[[], Learner],
                 icp_channel: str, rate_channel: str, say: Callable[[str], None] = lambda text: None):
        self.stages: list[Stage] = list(options.schedule)
        super().__init__(tracking, options, make_learner, icp_channel, say)
        self.actuators = self.actuators + [rate_channel]
        self.slew = options.rate_slew_bpm_per_s
        self._eval = None

    def reset(self, ctx) -> None:
        super().reset(ctx)
        self.si = -1
        self.pass_: _Pass | None = None
        self.rows = EvaluationRow(*([] for _ in columns(EvaluationRow)))
        self.theta_first: list[float] | None = None
        self.stage_start_it = 0
        self.rate = self.stages[0].rates[0]  # the rate commanded last
        self._slew_from, self._slew_t0 = self.rate, None
        self._next_stage(announce=ctx is not None)

    def open_results(self, results: ResultSink) -> None:
        super().open_results(results)
        import json

        self._eval = results.table(EvaluationRow.PATH, columns(EvaluationRow),
                                   attrs={"passes": json.dumps(PASSES),
                                          "stages": json.dumps(self._stage_facts())})

    def _stage_facts(self) -> list[dict]:
        return [{"label": s.label, "heart_rate_bpm": list(s.rates), "iterations": s.iterations,
                 "extra_iterations": s.extra_iterations, "ramp_s": s.ramp_s} for s in self.stages]

    def step(self, t: float, y: np.ndarray, u: np.ndarray, log: np.ndarray) -> None:
        super().step(t, y, u, log)
        self.rate = u[-1] = self._rate(t)

    def _rate(self, t: float) -> float:
        if self.phase == "done":
            return self.rate  # held: the run ends at this tick
        st = self.stages[min(max(self.si, 0), len(self.stages) - 1)]
        lo, hi = st.rates
        p = self.pass_
        if p is not None and st.is_ramp and np.isfinite(p.t0):
            return lo + (hi - lo) * min(max((t - p.t0) / st.ramp_s, 0.0), 1.0)
        if self._slew_t0 is None:
            self._slew_t0 = t
        step = self.slew * (t - self._slew_t0)
        return lo if abs(lo - self._slew_from) <= step else self._slew_from + np.sign(lo - self._slew_from) * step

    # -- stages and passes ---------------------------------------------------------
    def _next_stage(self, announce: bool = True) -> None:
        self.si += 1
        if self.si >= len(self.stages):
            self.phase, self.finished, self.pass_ = "done", True, None
            self.say("schedule done")
            return
        st = self.stages[self.si]
        if announce:
            self.say(f"stage {self.si + 1}/{len(self.stages)} '{st.label}': "
                     f"{'ramp ' if st.is_ramp else ''}{'-'.join(f'{r:g}' for r in st.rates[:1 + st.is_ramp])} BPM")
        self._start_pass(0, None)

    def _start_pass(self, kind: int, theta: list[float] | None) -> None:
        self.pass_ = _Pass(kind, self.stages[self.si])
        self._slew_from, self._slew_t0 = self.rate, None  # towards the pass's start rate
        self.phase = "pass"
        shape = replace(self.base_shape, magnitude_mm=0.0) if kind == 0 else \
            replace(self.base_shape, delay_s=theta[0], magnitude_mm=theta[1])
        self.tracking.request_shape(shape)

    def _pass_beat(self, period: BeatView, mean: float, amp: float) -> None:
        p, st, spec = self.pass_, self.pass_.stage, self.spec
        if not np.isfinite(p.t0):  # settling: the rate, the RR estimate and the memory
            if self.rate != st.rates[0]:
                return  # still moving to the pass's rate
            p.settle += 1
            conv = period.convergence_mm
            if p.settle <= self.skip or (not (np.isfinite(conv) and conv < spec.epsilon_mm)
                                         and p.settle < spec.max_settle_periods):
                return
            p.t0 = period.end_s
            return
        p.scored += 1
        theta = period.shape
        row = EvaluationRow(self.si, p.kind, period.start_s, period.end_s,
                            60.0 / (period.end_s - period.start_s), mean, amp,
                            theta.delay_s, theta.magnitude_mm)
        for name, _ in columns(EvaluationRow):
            getattr(self.rows, name).append(getattr(row, name))
        if self._eval is not None:
            self._eval.append([float(getattr(row, n)) for n, _ in columns(EvaluationRow)])
        if p.kind == 0:
            self.baseline_means.append(mean)
            self.baseline_amps.append(amp)
        if st.is_ramp and p.kind == 1:  # follow the rate: recommend from this beat's RR
            x = self._recommend(self._context(period))
            self.tracking.request_shape(replace(self.base_shape, delay_s=x[0], magnitude_mm=x[1]))
        done = (period.end_s >= p.t0 + st.ramp_s) if st.is_ramp else \
            p.scored >= (spec.baseline_periods if p.kind == 0 else spec.final_periods)
        if done:
            self._pass_done(period)

    def _pass_done(self, period: BeatView) -> None:
        kind, st = self.pass_.kind, self.pass_.stage
        if kind == 0:
            self.base_mean = float(np.mean(self.baseline_means))
            self.base_amp = float(np.mean(self.baseline_amps))
            self.baseline_means, self.baseline_amps = [], []
            self.say(f"  baseline: mean {self.base_mean:.3f} mmHg, peak-to-peak {self.base_amp:.3f} mmHg")
            if st.learns:
                self.phase, self.pass_ = "learning", None
                self.stage_start_it = len(self.iterations)
                self._next_theta(period)
                return
            self._start_contextual(period)
        elif kind == 1 and self.theta_first is not None:
            self._report_pass()
            self._start_pass(2, self.theta_first)
        else:
            self._report_pass()
            self._next_stage()

    def _start_contextual(self, period: BeatView) -> None:
        """Recommend at the stage's measured resting rate (a ramp: at its start)."""
        st = self.stages[self.si]
        if st.is_ramp:
            bpm = st.rates[0]
        else:
            base = (np.asarray(self.rows.stage) == self.si) & (np.asarray(self.rows.kind) == 0)
            bpm = 60.0 / float(np.mean(60.0 / np.asarray(self.rows.heart_rate_bpm)[base]))
        ctx = self._context(period) | {"rr_s": 60.0 / bpm, "heart_rate_bpm": bpm}
        self._start_pass(1, self._recommend(ctx))

    def _recommend(self, context: dict[str, float]) -> list[float]:
        rec = getattr(self.learner, "recommend", None)
        if rec is None:  # a learner without a context: its best told point
            return list(self._best_of(self.iterations))
        return [float(v) for v in rec(context)]

    @staticmethod
    def _best_of(its: Sequence[Iteration]) -> list[float]:
        best = max((it for it in its if np.isfinite(it.J)), key=lambda it: it.J)
        return [best.delay_s, best.magnitude_mm]

    def _report_pass(self) -> None:
        entries = evaluation_entries(self.rows, self._stage_facts())
        e = next((e for e in entries if e["label"] == self.stages[self.si].label), None)
        if e is None:
            return
        name = PASSES[self.pass_.kind]
        amp = e["amplification"] if self.pass_.kind == 1 else e.get("non_contextual_amplification")
        rise = e["max_mean_increase_pct"] if self.pass_.kind == 1 else \
            e.get("non_contextual_max_mean_increase_pct")
        self.say(f"  {name} at {e['heart_rate_bpm'][0]:.1f}-{e['heart_rate_bpm'][1]:.1f} BPM: "
                 f"amplification {amp:.3f}, max mean increase {rise:.2f} %")

    # -- the loop's hooks ------------------------------------------------------------
    def _on_period(self, period: BeatView) -> None:
        beat = self._beat_icp()
        if beat is None:
            return
        p, mean, amp = beat
        if self.phase == "learning":
            self._learning(period, p, mean, amp)
        elif self.phase == "pass":
            self._pass_beat(period, mean, amp)

    def _learning_target(self) -> int:
        return self.stage_start_it + self.stages[self.si].learns

    def _learning_done(self, period: BeatView, best: Iteration) -> None:
        if self.theta_first is None and self.stages[self.si].iterations:
            self.theta_first = self._best_of(self.iterations[self.stage_start_it:])
        self._start_contextual(period)

    def summary_blocks(self) -> dict:
        blocks = super().summary_blocks()
        entries = evaluation_entries(self.rows, self._stage_facts())
        learning = blocks["learning"] | {"complete": self.phase == "done",
                                         "evaluation": entries, "stages": self._stage_facts()}
        if self.theta_first is not None:
            learning["theta_first"] = {"delay_s": self.theta_first[0],
                                       "magnitude_mm": self.theta_first[1]}
        if entries:  # the worst entry: what the schedule achieves everywhere
            worst = max(entries, key=lambda e: abs(e["amplification"] - 2.0))
            learning |= {"worst_amplification": worst["amplification"],
                         "max_mean_increase_pct": max(e["max_mean_increase_pct"] for e in entries)}
        return {"learning": learning, "icp": blocks["icp"]}
