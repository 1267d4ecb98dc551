"""Algorithm 1: offset-free MPC with reference learning, as one controller for the master.

Phases, beat by beat (a beat = the time between two triggers of the tracking layer):
  1. baseline: the pulse magnitude is zero (the motor holds the baseline); after
     `skip` beats, `baseline_periods` beats give the baseline mean, peak-to-peak and AMP;
  2. learning: for each theta asked from the learner (the pulse parameters of
     `options.free_parameters()`, by default delay and magnitude), the motor
     first rests at the baseline for the option `rest_periods` beats (not before the
     first theta: the baseline is its rest), whose mean after the first beat is the
     iteration's rest mean; then the beats are counted only once the disturbance memory
     has settled (max change < epsilon); the cost J (icpwb.learning.cost.target_cost
     with the options' waveform targets) is the average over `periods` counted beats, its
     mean term taken against the rest mean, then told to the learner.
     A theta whose memory does not settle within `max_settle_periods` beats is scored on
     the beats that follow anyway and flagged `settled = 0`;
  3. rest and final: the motor rests at the baseline for `final_rest_periods` beats
     (the mean over all but the first is the final run's rest mean), then theta_best is
     applied, and after it settles `final_periods` beats give the actuated mean,
     peak-to-peak, AMP and P2/P1 (the paper's final run from steady state, Fig. 7);
  4. done: the controller reports `finished`, and the master ends the run.
The rest mean is the drift-free reference: CSF drains through R_out with a time constant
of minutes, so the mean at rest before a scored window differs from the initial baseline.
Results go to the run file as they arise (icpwb.learning.io), progress lines to `say`.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
import numpy as np

from icpwb.cosim.results.beats import mean_and_p2p
from icpwb.cosim.results.waveform import p2_p1_ratio
from icpwb.cosim.plugins import BeatView, Controller, LearnableController, Learner, ResultSink

from .cost import PAPER_TARGETS, amplification, beat_amp, mean_rise_pct, target_cost
from .io import IterationRow, LearningWriter, NullSink, PeriodRow, PosteriorRow

# the final run's fields that /learning/info keeps up to date beat by beat
FINAL_INFO = ("actuated_mean_mmHg", "actuated_p2p_mmHg", "actuated_amp_mmHg", "amplification",
              "amplification_amp", "max_mean_increase_pct", "max_mean_increase_vs_rest_pct",
              "actuated_p2_p1")


@dataclass
class Iteration(IterationRow):
    costs: list = field(default_factory=list)
    amps: list = field(default_factory=list)
    means: list = field(default_factory=list)
    periods: list = field(default_factory=list)  # PeriodRow of each beat
    rest_left: int = 0  # beats still to rest before theta is requested
    rest_means: list = field(default_factory=list)


class LearningController(Controller):
    """Drives a controller (`icpwb.cosim.plugins.LearnableController`) with the learner
    that `make_learner()` returns (a new one at each reset)."""

    def __init__(self, tracking: LearnableController, options, make_learner: Callable[[], Learner], icp_channel: str,
                 say: Callable[[str], None] = lambda text: None, skip_periods: int = 2,
                 final_rest_periods: int = 6, grid: tuple[int, int] = (21, 22)):
        self.tracking, self.spec, self.make_learner, self.say = tracking, options, make_learner, say
        self.measurements = list(tracking.measurements) + [icp_channel]
        self.actuators = list(tracking.actuators)
        self.log_channels = list(tracking.log_channels) + [("iteration", "1"), ("counted", "1")]
        self.measurement_units = {**(getattr(tracking, "measurement_units", None) or {}),
                                  icp_channel: "mmHg"}
        self.references = dict(getattr(tracking, "references", None) or {})
        self.n_track_log = len(tracking.log_channels)
        self._views: tuple = (None, None)  # (y, log, the tracking's part of each), see step
        self.skip, self.final_rest_periods = skip_periods, final_rest_periods
        # theta's names and the cost's waveform terms (a learning section without them:
        # the paper's two parameters and amplitude term)
        self.names = tuple(getattr(options, "free_parameters", lambda: ("delay_s", "magnitude_mm"))())
        self.targets = getattr(options, "cost_targets", lambda: PAPER_TARGETS)()
        self.grid_x = np.linspace(*options.delay_s, grid[0])
        self.grid_y = np.linspace(*options.magnitude_mm, grid[1])
        self.base_shape = tracking.shape
        self.out = LearningWriter(NullSink(), {}, self.grid_x, self.grid_y)
        tracking.on_period = self._on_period
        self.reset(None)

    # -- controller protocol -------------------------------------------------------
    def reset(self, ctx) -> None:
        self.tracking.reset(ctx)
        self.tracking.shape = replace(self.base_shape, magnitude_mm=0.0)  # parked at baseline
        self.tracking.pending = None
        self.learner = self.make_learner()
        self.phase = "baseline"
        self.icp = np.zeros(int(round(3.0 / self.tracking.dt)))
        self.n_icp = 0
        self.beats_seen = 0
        self.baseline_means: list[float] = []
        self.baseline_amps: list[float] = []
        self.baseline_h1: list[float] = []  # AMP (first harmonic) of each baseline beat
        self.baseline_ratios: list[float] = []  # P2/P1 of each baseline beat
        self.base_mean = self.base_amp = self.base_h1 = float("nan")
        self.iterations: list[Iteration] = []
        self.final_means: list[float] = []
        self.final_amps: list[float] = []
        self.final_h1: list[float] = []
        self.final_ratios: list[float] = []
        self.rest: list[tuple[float, float, float, float]] = []  # (start_s, mean, p2p, AMP)
        self.final_settle = 0
        self.gp_s = 0.0
        self.finished = False
        self._counted_flag = 0.0

    def open_results(self, results: ResultSink) -> None:
        s = self.spec
        facts = {"energy": s.energy, "delay_bounds": np.asarray(s.delay_s, float),
                 "magnitude_bounds": np.asarray(s.magnitude_mm, float),
                 "free_parameters": ",".join(self.names),
                 "targets": ", ".join(f"{t.metric} {t.value:g} (weight {t.weight:g})" for t in self.targets)}
        for name in self.names:
            facts[f"{name}_bounds"] = np.asarray(getattr(s, name), float)
        self.out = LearningWriter(results, facts, self.grid_x, self.grid_y)
        self.out.info(beta=s.beta, cost_lambda=s.cost_lambda, n_random=s.random_points,
                      epsilon_mm=s.epsilon_mm, periods_per_iteration=s.periods)

    def step(self, t: float, y: np.ndarray, u: np.ndarray, log: np.ndarray) -> None:
        views = self._views
        if views[0] is not y or views[1] is not log:  # the master passes the same buffers each tick
            views = self._views = (y, log, y[:-1], log[: self.n_track_log])
        self.tracking.step(t, views[2], u, views[3])
        if self.n_icp < len(self.icp):
            self.icp[self.n_icp] = y.item(-1)
            self.n_icp += 1
        n = self.n_track_log
        log[n] = len(self.iterations) if self.phase == "learning" else 0
        log[n + 1] = self._counted_flag

    # -- per beat ------------------------------------------------------------------
    def _amp(self, p: np.ndarray) -> float:
        """AMP (first harmonic) of one beat's controller-rate ICP samples."""
        return beat_amp(p, self.tracking.dt)

    def _beat_icp(self) -> tuple[np.ndarray, float, float] | None:
        """The ICP samples of the beat that just ended, its mean and peak-to-peak (None
        for a beat too short to judge)."""
        p = self.icp[: self.n_icp].copy()
        self.n_icp = 0
        self.beats_seen += 1
        if p.size < 10:
            return None
        return (p, *mean_and_p2p(p))

    def _on_period(self, period: BeatView) -> None:
        beat = self._beat_icp()
        if beat is None:
            return
        p, mean, amp = beat
        if self.phase == "baseline":
            self._baseline(period, p, mean, amp)
        elif self.phase == "learning":
            self._learning(period, p, mean, amp)
        elif self.phase == "rest":
            self._rest(period, p, mean, amp)
        elif self.phase == "final":
            self._final(period, p, mean, amp)

    def _baseline(self, period: BeatView, p: np.ndarray, mean: float, amp: float) -> None:
        if self.beats_seen <= self.skip:
            return
        if not self.baseline_means:
            self.out.info(baseline_start_s=period.start_s)
        self.baseline_means.append(mean)
        self.baseline_amps.append(amp)
        self.baseline_h1.append(self._amp(p))
        self.baseline_ratios.append(p2_p1_ratio(p))
        if len(self.baseline_means) >= self.spec.baseline_periods:
            self.base_mean = float(np.mean(self.baseline_means))
            self.base_amp = float(np.mean(self.baseline_amps))
            self.base_h1 = float(np.mean(self.baseline_h1))
            self.out.info(baseline_end_s=period.end_s, baseline_mean_mmHg=self.base_mean,
                          baseline_p2p_mmHg=self.base_amp, p2p_ref_mmHg=2.0 * self.base_amp,
                          baseline_amp_mmHg=self.base_h1)
            self.say(f"baseline: mean {self.base_mean:.3f} mmHg, peak-to-peak {self.base_amp:.3f} mmHg"
                     f" over {len(self.baseline_means)} beats")
            self.phase = "learning"
            self._next_theta(period)

    def _learning(self, period: BeatView, p: np.ndarray, mean: float, amp: float) -> None:
        it = self.iterations[-1]
        spec = self.spec
        if it.rest_left > 0:
            self._iteration_rest(it, period, mean)
            return
        J = target_cost(p, self.tracking.dt, self.targets,
                        {"mean": self.base_mean, "p2p": self.base_amp, "amp": self.base_h1,
                         "rest_mean": it.rest_mean_mmHg},
                        spec.cost_lambda, spec.energy)
        conv = period.convergence_mm
        settled_now = np.isfinite(conv) and conv < spec.epsilon_mm
        waited_out = it.settle_periods >= spec.max_settle_periods
        counted = bool(settled_now or waited_out)
        if counted:
            if waited_out and not settled_now:
                it.settled = 0
            it.costs.append(J)
            it.amps.append(amp)
            it.means.append(mean)
            it.counted_periods += 1
        else:
            it.settle_periods += 1
        self._counted_flag = 1.0 if counted else 0.0
        it.periods.append(PeriodRow(period.start_s, period.end_s, it.iteration, int(counted),
                                    conv, mean, amp, J))
        if it.counted_periods >= spec.periods:
            it.J = float(np.mean(it.costs))
            it.p2p_mmHg, it.mean_mmHg = float(np.mean(it.amps)), float(np.mean(it.means))
            it.end_s = period.end_s
            self.out.periods(it.periods)  # written with their iteration: one slow tick, not many
            self.out.iteration(it)
            t0 = time.perf_counter()
            # safe BO's mean constraint: against the rest just before, not the drifted start
            self.learner.tell([getattr(it, n) for n in self.names], self._counted_context(it), it.J,
                              {"amplification": amplification(it.p2p_mmHg, self.base_amp),
                               "mean_increase_mmHg": it.mean_mmHg - it.rest_mean_mmHg,
                               "baseline_mean_mmHg": it.rest_mean_mmHg,
                               "settled": float(it.settled)})
            best = self._best()
            self.out.info(theta_best_delay_s=best.delay_s, theta_best_magnitude_mm=best.magnitude_mm,
                          J_best=best.J)
            if len(self.iterations) < self._learning_target():
                self._next_theta(period, posterior=True, rest=True)
            else:
                self._learning_done(period, best)
            self.gp_s += time.perf_counter() - t0
            self.say(f"iteration {it.iteration:2d}/{spec.iterations}: delay {it.delay_s:.3f} s, "
                     f"magnitude {it.magnitude_mm:.3f} mm -> J {it.J:+.4f} "
                     f"(amplification {amplification(it.p2p_mmHg, self.base_amp):.3f}, settle {it.settle_periods}"
                     f"{'' if it.settled else ', NOT settled'}); best J {best.J:+.4f} at "
                     f"({best.delay_s:.3f} s, {best.magnitude_mm:.3f} mm)")

    @staticmethod
    def _context(period: BeatView) -> dict[str, float]:
        """What the learner is asked in: the beat that just ended."""
        rr = period.end_s - period.start_s
        return {"t_s": period.end_s, "rr_s": rr, "heart_rate_bpm": 60.0 / rr}

    @staticmethod
    def _counted_context(it: Iteration) -> dict[str, float]:
        """What a J was measured in: the mean RR of the beats it was scored on."""
        rr = float(np.mean([row.end_s - row.start_s for row in it.periods if row.counted]))
        return {"t_s": it.periods[-1].end_s, "rr_s": rr, "heart_rate_bpm": 60.0 / rr}

    def _learning_target(self) -> int:
        """Iterations to finish before `_learning_done`."""
        return self.spec.iterations

    def _learning_done(self, period: BeatView, best: Iteration) -> None:
        self._start_final(period.end_s, best)

    def _best(self) -> Iteration:
        done = [it for it in self.iterations if np.isfinite(it.J)]
        return max(done, key=lambda it: it.J, default=self.iterations[-1])

    def _next_theta(self, period: BeatView, posterior: bool = False, rest: bool = False) -> None:
        """Ask for the next theta; after a fit, store the learner's posterior (if it has one).
        `rest`: park the motor for the option `rest_periods` beats first (after a baseline
        its mean is the rest mean already)."""
        post = getattr(self.learner, "posterior", None)
        # Fig. 5's surface is over (delay, magnitude): kept where theta starts with them
        on_grid = self.names[:2] == ("delay_s", "magnitude_mm")
        post = post(self.grid_x, self.grid_y) if posterior and post is not None and on_grid else None
        x = self.learner.ask(self._context(period))
        shape = self._shape(x)
        if post is not None:
            self.out.posterior(PosteriorRow(len(self.iterations), x[0], x[1]), post)
        # the latest rest measured, until this iteration's own rest beats replace it
        last_rest = self.iterations[-1].rest_mean_mmHg if rest and self.iterations else self.base_mean
        it = Iteration(len(self.iterations) + 1, shape.delay_s, shape.magnitude_mm, period.end_s,
                       rise_s=shape.rise_s, up_s=shape.up_s, fall_s=shape.fall_s,
                       neg_magnitude_mm=shape.neg_magnitude_mm, rest_mean_mmHg=last_rest)
        self.iterations.append(it)
        if rest and self.spec.rest_periods > 0:
            it.rest_left = self.spec.rest_periods
            self.tracking.request_shape(replace(self.base_shape, magnitude_mm=0.0))
        else:
            self._request_theta(it)

    def _shape(self, theta):
        """The reference pulse of theta: the scenario's pulse with the free parameters set."""
        return replace(self.base_shape, **{n: float(v) for n, v in zip(self.names, theta)})

    def _request_theta(self, it: Iteration) -> None:
        self.tracking.request_shape(self._shape([getattr(it, n) for n in self.names]))

    def _iteration_rest(self, it: Iteration, period: BeatView, mean: float) -> None:
        """A rest beat before `it`: the first still finishes the last pulse; the mean of
        the others is the iteration's rest mean. The last one requests theta."""
        it.rest_left -= 1
        if it.rest_left < self.spec.rest_periods - 1:
            it.rest_means.append(mean)
        if it.rest_left == 0:
            if it.rest_means:
                it.rest_mean_mmHg = float(np.mean(it.rest_means))
            it.start_s = period.end_s
            self._request_theta(it)

    def _start_final(self, t: float, best: Iteration) -> None:
        """Park the motor at the baseline for a few beats, so that the final run at
        theta_best starts from the resting waveform, as in the paper's Fig. 7."""
        self.phase = "rest"
        self.rest_left = self.final_rest_periods
        self.rest = []
        self.best = [getattr(best, n) for n in self.names]
        self.tracking.request_shape(replace(self.base_shape, magnitude_mm=0.0))

    def _rest(self, period: BeatView, p: np.ndarray, mean: float, amp: float) -> None:
        self.rest_left -= 1
        if self.rest_left < self.final_rest_periods - 1:  # the first beat ends the last pulse
            self.rest.append((period.start_s, mean, amp, self._amp(p)))
        if self.rest_left <= 0:
            self.phase = "final"
            if self.rest:
                r = np.array(self.rest)
                self.out.info(rest_start_s=r[0, 0], rest_mean_mmHg=r[:, 1].mean(),
                              rest_p2p_mmHg=r[:, 2].mean(), rest_amp_mmHg=r[:, 3].mean())
            self.out.info(final_start_s=period.end_s)
            self.tracking.request_shape(self._shape(self.best))

    def _final(self, period: BeatView, p: np.ndarray, mean: float, amp: float) -> None:
        conv = period.convergence_mm
        if not (np.isfinite(conv) and conv < self.spec.epsilon_mm) and \
                self.final_settle < self.spec.max_settle_periods:
            self.final_settle += 1
            return
        self.final_means.append(mean)
        self.final_amps.append(amp)
        self.final_h1.append(self._amp(p))
        self.final_ratios.append(p2_p1_ratio(p))
        icp = self.summary_blocks()["icp"]
        self.out.info(**{k: icp[k] for k in FINAL_INFO if icp.get(k) is not None})
        if len(self.final_means) >= self.spec.final_periods:
            self.out.info(final_end_s=period.end_s)
            self.phase = "done"
            self.finished = True
            self.say(f"final run at theta_best: amplification {icp['amplification']:.3f} "
                     f"(AMP {icp['amplification_amp']:.3f}), max mean increase "
                     f"{icp['max_mean_increase_pct']:.2f} % ({icp['max_mean_increase_vs_rest_pct']:.2f} % "
                     f"against the rest before it)")

    # -- results -------------------------------------------------------------------
    def summary(self) -> dict:
        return self.tracking.summary() | {"phase": self.phase, "gp_time_s": self.gp_s,
                                          "learner": self.learner.state()}

    def summary_blocks(self) -> dict:
        """The summary.json `learning` and `icp` blocks."""
        done = [it for it in self.iterations if np.isfinite(it.J)]
        learning = {"iterations": len(done), "complete": self.phase == "done",
                    "energy": self.spec.energy,
                    "unsettled_iterations": sum(1 for it in done if not it.settled)}
        if done:
            best = self._best()
            learning |= {"theta_best": {"delay_s": best.delay_s, "magnitude_mm": best.magnitude_mm}
                         | {n: getattr(best, n) for n in self.names},
                         "J_best": best.J, "best_iteration": best.iteration,
                         # simulated, from the first theta to the last one's score
                         "learning_time_s": done[-1].end_s - done[0].start_s,
                         "settle_periods": sum(it.settle_periods for it in done),
                         # the worst point evaluated while learning (what safe BO bounds)
                         "max_mean_increase_during_learning_pct": float(max(
                             mean_rise_pct(it.mean_mmHg, self.base_mean)
                             for it in done)),
                         "max_mean_increase_during_learning_vs_rest_pct": float(max(
                             mean_rise_pct(it.mean_mmHg, it.rest_mean_mmHg)
                             for it in done))}
        base_ratios = np.asarray(self.baseline_ratios, float)
        icp = {"baseline_mean_mmHg": self.base_mean, "baseline_p2p_mmHg": self.base_amp,
               "baseline_amp_mmHg": self.base_h1, "free_parameters": list(self.names),
               "baseline_p2_p1": (float(np.nanmedian(base_ratios)) if np.isfinite(base_ratios).any()
                                  else None)}
        if self.rest:
            icp["rest_mean_mmHg"] = float(np.mean([r[1] for r in self.rest]))
        if self.final_means:
            means = np.array(self.final_means)
            rest = icp.get("rest_mean_mmHg", self.base_mean)
            ratios = np.array(self.final_ratios)
            icp |= {"actuated_mean_mmHg": float(means.mean()),
                    "actuated_p2p_mmHg": float(np.mean(self.final_amps)),
                    "actuated_amp_mmHg": float(np.mean(self.final_h1)),
                    "amplification": amplification(np.mean(self.final_amps), self.base_amp),
                    "amplification_amp": amplification(np.mean(self.final_h1), self.base_h1),
                    "max_mean_increase_pct": mean_rise_pct(means.max(), self.base_mean),
                    "max_mean_increase_vs_rest_pct": mean_rise_pct(means.max(), rest),
                    "actuated_p2_p1": (float(np.nanmedian(ratios)) if np.isfinite(ratios).any()
                                       else None),
                    "final_periods": len(self.final_means)}
        return {"learning": learning, "icp": icp}
