"""Algorithm 1: offset-free MPC with reference learning, as one controller for the master.

Phases, beat by beat (a beat = the time between two triggers of the tracking layer):
  1. baseline: the pulse magnitude is zero (the motor holds the baseline); after
     `skip` beats, `baseline_periods` beats give the baseline mean and peak-to-peak ICP;
  2. learning: for each theta = (delay, magnitude) asked from the optimiser, the beats
     are counted only once the disturbance memory has settled (max change < epsilon);
     the cost J is the average over `periods` counted beats, then told to the optimiser.
     A theta whose memory does not settle within `max_settle_periods` beats is scored on
     the beats that follow anyway and flagged `settled = 0`;
  3. rest and final: the motor rests at the baseline for `rest_periods` beats, then
     theta_best is applied, and after it settles `final_periods` beats give the actuated
     mean and peak-to-peak ICP (the paper's final run from steady state, Fig. 7);
  4. done: the controller reports `finished`, and the master ends the run.
"""
from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import h5py
import numpy as np

from control.tracking import Period, TrackingController

from .bo import UCBOptimizer
from .cost import beat_metrics, cost


@dataclass
class Iteration:
    iteration: int
    delay_s: float
    magnitude_mm: float
    start_s: float
    J: float = float("nan")
    settle_periods: int = 0
    counted_periods: int = 0
    settled: int = 1
    end_s: float = float("nan")
    amp_mmHg: float = float("nan")
    mean_mmHg: float = float("nan")
    costs: list = field(default_factory=list)
    amps: list = field(default_factory=list)
    means: list = field(default_factory=list)


class LearningController:
    def __init__(self, tracking: TrackingController, spec, seed: int, icp_channel: str = "Phantom.icp",
                 skip_periods: int = 2, final_periods: int = 10, rest_periods: int = 6,
                 energy: str = "mean",
                 grid: tuple[int, int] = (21, 22), verbose: bool = True):
        self.tracking, self.spec, self.seed = tracking, spec, seed
        self.measurements = list(tracking.measurements) + [icp_channel]
        self.actuators = list(tracking.actuators)
        self.log_channels = list(tracking.log_channels) + [("iteration", "1"), ("counted", "1")]
        self.n_track_log = len(tracking.log_channels)
        self.skip, self.final_periods, self.energy = skip_periods, final_periods, energy
        self.rest_periods = rest_periods
        self.grid_x = np.linspace(*spec.delay_s, grid[0])
        self.grid_y = np.linspace(*spec.magnitude_mm, grid[1])
        self.verbose = verbose
        self.base_shape = tracking.shape
        tracking.on_period = self._on_period
        self.reset(None)

    # -- controller protocol -------------------------------------------------------
    def reset(self, ctx) -> None:
        self.tracking.reset(ctx)
        self.tracking.shape = replace(self.base_shape, magnitude_mm=0.0)  # parked at baseline
        self.tracking.pending = None
        self.opt = UCBOptimizer([tuple(self.spec.delay_s), tuple(self.spec.magnitude_mm)],
                                beta=self.spec.beta, n_random=self.spec.random_points, seed=self.seed)
        self.phase = "baseline"
        self.icp = np.zeros(int(round(3.0 / self.tracking.dt)))
        self.n_icp = 0
        self.beats_seen = 0
        self.baseline_means: list[float] = []
        self.baseline_amps: list[float] = []
        self.base_mean = self.base_amp = float("nan")
        self.iterations: list[Iteration] = []
        self.periods: list[tuple] = []
        self.posteriors: list[tuple] = []
        self.final: dict = {}
        self.final_means: list[float] = []
        self.final_amps: list[float] = []
        self.final_settle = 0
        self.times = {"gp_s": 0.0, "baseline_start_s": float("nan"), "baseline_end_s": float("nan"),
                      "final_start_s": float("nan"), "final_end_s": float("nan")}
        self.finished = False
        self._counted_flag = 0.0

    def step(self, t: float, y: np.ndarray, u: np.ndarray, log: np.ndarray) -> None:
        self.tracking.step(t, y[:-1], u, log[: self.n_track_log])
        if self.n_icp < len(self.icp):
            self.icp[self.n_icp] = y[-1]
            self.n_icp += 1
        log[self.n_track_log] = len(self.iterations) if self.phase == "learning" else 0
        log[self.n_track_log + 1] = self._counted_flag

    # -- per beat ------------------------------------------------------------------
    def _on_period(self, period: Period) -> None:
        p = self.icp[: self.n_icp].copy()
        self.n_icp = 0
        self.beats_seen += 1
        if p.size < 10:
            return
        mean, amp = beat_metrics(p)
        if self.phase == "baseline":
            self._baseline(period, mean, amp)
        elif self.phase == "learning":
            self._learning(period, p, mean, amp)
        elif self.phase == "rest":
            self._rest(period)
        elif self.phase == "final":
            self._final(period, mean, amp)

    def _baseline(self, period: Period, mean: float, amp: float) -> None:
        if self.beats_seen <= self.skip:
            return
        if not self.baseline_means:
            self.times["baseline_start_s"] = period.start_s
        self.baseline_means.append(mean)
        self.baseline_amps.append(amp)
        if len(self.baseline_means) >= self.spec.baseline_periods:
            self.base_mean = float(np.mean(self.baseline_means))
            self.base_amp = float(np.mean(self.baseline_amps))
            self.times["baseline_end_s"] = period.end_s
            self._say(f"baseline: mean {self.base_mean:.3f} mmHg, peak-to-peak {self.base_amp:.3f} mmHg"
                      f" over {len(self.baseline_means)} beats")
            self.phase = "learning"
            self._next_theta(period.end_s)

    def _learning(self, period: Period, p: np.ndarray, mean: float, amp: float) -> None:
        it = self.iterations[-1]
        spec = self.spec
        J = cost(p, 2.0 * self.base_amp, self.base_mean, spec.cost_lambda, self.energy)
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
        self.periods.append((period.start_s, period.end_s, it.iteration, int(counted), conv, mean, amp, J))
        if it.counted_periods >= spec.periods:
            it.J = float(np.mean(it.costs))
            it.amp_mmHg, it.mean_mmHg = float(np.mean(it.amps)), float(np.mean(it.means))
            it.end_s = period.end_s
            t0 = time.perf_counter()
            self.opt.tell([it.delay_s, it.magnitude_mm], it.J)
            post = self.opt.posterior(self.grid_x, self.grid_y)
            best_x, best_J = self.opt.best
            if len(self.iterations) < spec.iterations:
                self._next_theta(period.end_s, post)
            else:
                self._start_final(period.end_s, best_x)
            self.times["gp_s"] += time.perf_counter() - t0
            self._say(f"iteration {it.iteration:2d}/{spec.iterations}: delay {it.delay_s:.3f} s, "
                      f"magnitude {it.magnitude_mm:.3f} mm -> J {it.J:+.4f} "
                      f"(amplification {it.amp_mmHg / self.base_amp:.3f}, settle {it.settle_periods}"
                      f"{'' if it.settled else ', NOT settled'}); best J {best_J:+.4f} at "
                      f"({best_x[0]:.3f} s, {best_x[1]:.3f} mm)")

    def _next_theta(self, t: float, post=None) -> None:
        x = self.opt.ask()
        if post is not None:
            self.posteriors.append((len(self.opt.J), post, x))
        self.iterations.append(Iteration(len(self.iterations) + 1, x[0], x[1], t))
        self.tracking.request_shape(replace(self.base_shape, delay_s=x[0], magnitude_mm=x[1]))

    def _start_final(self, t: float, best_x) -> None:
        """Park the motor at the baseline for a few beats, so that the final run at
        theta_best starts from the resting waveform, as in the paper's Fig. 7."""
        self.phase = "rest"
        self.rest_left = self.rest_periods
        self.best = best_x
        self.tracking.request_shape(replace(self.base_shape, magnitude_mm=0.0))

    def _rest(self, period: Period) -> None:
        self.rest_left -= 1
        if self.rest_left <= 0:
            self.phase = "final"
            self.times["final_start_s"] = period.end_s
            self.tracking.request_shape(replace(self.base_shape, delay_s=self.best[0],
                                                magnitude_mm=self.best[1]))

    def _final(self, period: Period, mean: float, amp: float) -> None:
        conv = period.convergence_mm
        if not (np.isfinite(conv) and conv < self.spec.epsilon_mm) and \
                self.final_settle < self.spec.max_settle_periods:
            self.final_settle += 1
            return
        self.final_means.append(mean)
        self.final_amps.append(amp)
        if len(self.final_means) >= self.final_periods:
            self.times["final_end_s"] = period.end_s
            self.phase = "done"
            self.finished = True
            s = self.summary_blocks()
            self._say(f"final run at theta_best: amplification {s['icp']['amplification']:.3f}, "
                      f"max mean increase {s['icp']['max_mean_increase_pct']:.2f} %")

    def _say(self, text: str) -> None:
        if self.verbose and not os.environ.get("ICPWB_QUIET"):
            print(text, file=sys.stderr, flush=True)

    # -- results -------------------------------------------------------------------
    def summary(self) -> dict:
        return self.tracking.summary() | {"phase": self.phase, "gp_time_s": self.times["gp_s"]}

    def summary_blocks(self) -> dict:
        """The summary.json `learning` and `icp` blocks."""
        done = [it for it in self.iterations if np.isfinite(it.J)]
        learning = {"iterations": len(done), "complete": self.phase == "done",
                    "energy": self.energy, "unsettled_iterations": sum(1 for it in done if not it.settled)}
        if done:
            best = max(done, key=lambda it: it.J)
            learning |= {"theta_best": {"delay_s": best.delay_s, "magnitude_mm": best.magnitude_mm},
                         "J_best": best.J, "best_iteration": best.iteration}
        icp = {"baseline_mean_mmHg": self.base_mean, "baseline_amp_mmHg": self.base_amp}
        if self.final_means:
            means = np.array(self.final_means)
            icp |= {"actuated_mean_mmHg": float(means.mean()),
                    "actuated_amp_mmHg": float(np.mean(self.final_amps)),
                    "amplification": float(np.mean(self.final_amps) / self.base_amp),
                    "max_mean_increase_pct": float(100.0 * (means.max() - self.base_mean) / self.base_mean),
                    "final_periods": len(self.final_means)}
        return {"learning": learning, "icp": icp}

    def write_results(self, path: Path) -> None:
        """The /learning group of the run file (called once the run file is closed)."""
        blocks = self.summary_blocks()
        with h5py.File(path, "r+") as f:
            g = f.require_group("learning")
            for name in list(g):
                del g[name]
            attrs = {"baseline_mean_mmHg": self.base_mean, "baseline_amp_mmHg": self.base_amp,
                     "amp_ref_mmHg": 2.0 * self.base_amp, "cost_lambda": self.spec.cost_lambda,
                     "beta": self.spec.beta, "delay_bounds": list(self.spec.delay_s),
                     "magnitude_bounds": list(self.spec.magnitude_mm),
                     "n_random": self.spec.random_points, "energy": self.energy,
                     "epsilon_mm": self.spec.epsilon_mm, "periods_per_iteration": self.spec.periods}
            attrs |= {k: v for k, v in self.times.items() if k != "gp_s"}
            lb, ib = blocks["learning"], blocks["icp"]
            if "theta_best" in lb:
                attrs |= {"theta_best_delay_s": lb["theta_best"]["delay_s"],
                          "theta_best_magnitude_mm": lb["theta_best"]["magnitude_mm"], "J_best": lb["J_best"]}
            for key in ("actuated_mean_mmHg", "actuated_amp_mmHg", "amplification", "max_mean_increase_pct"):
                if key in ib:
                    attrs[key] = ib[key]
            for k, v in attrs.items():
                g.attrs[k] = v
            cols = ["iteration", "delay_s", "magnitude_mm", "J", "settle_periods", "counted_periods",
                    "settled", "start_s", "end_s", "amp_mmHg", "mean_mmHg"]
            it_g = g.create_group("iterations")
            for c in cols:
                it_g.create_dataset(c, data=np.array([getattr(it, c) for it in self.iterations], dtype="f8"))
            pcols = ["start_s", "end_s", "iteration", "counted", "convergence_mm", "mean_mmHg", "amp_mmHg", "J"]
            per = np.array(self.periods, dtype="f8").reshape(-1, len(pcols))
            p_g = g.create_group("periods")
            for j, c in enumerate(pcols):
                p_g.create_dataset(c, data=per[:, j])
            if self.posteriors:
                q = g.create_group("posterior")
                q.create_dataset("grid_delay_s", data=self.grid_x)
                q.create_dataset("grid_magnitude_mm", data=self.grid_y)
                for name in ("mean", "std", "acquisition"):
                    q.create_dataset(name, data=np.stack([getattr(p, name) for _, p, _ in self.posteriors]))
                q.create_dataset("after_iteration", data=np.array([n for n, _, _ in self.posteriors], "f8"))
                q.create_dataset("next_delay_s", data=np.array([x[0] for _, _, x in self.posteriors]))
                q.create_dataset("next_magnitude_mm", data=np.array([x[1] for _, _, x in self.posteriors]))
