"""The target side (`icpwb bench serve`): the scenario's tracking controller against its
FMU plant, the pulse it tracks set over the link, each ended beat sent back.

The controller is the one `icpwb run` builds; `LinkTarget` takes the place the learning
loop takes locally (icpwb.learning.loop.LearningController) and forwards what the loop
reads and writes. With `--pacing none` the exchange is in lockstep: at each trigger the
master waits for the host's answer, so a run over the link steps exactly as a local one.
Under `plant.pacing: realtime` the exchange waits all the same (on a local link a small
part of a tick; the master counts it as lateness).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields, replace

import numpy as np

from icpwb.errors import ConfigError, RunFailed
from icpwb.cosim.config.scenario import Loaded
from icpwb.cosim.plugins import BeatView, Controller, ControllerError, LearnableController, learnable
from icpwb.cosim.results.beats import mean_and_p2p
from icpwb.cosim.run.runner import make_controller, run_scenario, with_overrides

from . import frame as fr
from .endpoint import Endpoint
from .transport import Faults, FaultyTransport, LinkError, open_transport, parse_url

PACINGS = ("none", "realtime")


def shape_values(shape) -> list[float]:
    """A pulse shape's fields in declaration order (the order CMD carries them in)."""
    return [float(getattr(shape, f.name)) for f in fields(shape)]


class LinkTarget(Controller):
    """Steps `tracking`, collects each beat's ICP samples, and at each trigger sends the
    beat (BEAT) and applies the pulse shape the host answers with (CMD)."""

    def __init__(self, tracking: LearnableController, endpoint: Endpoint, start: fr.Frame,
                 start_shape: list[float], icp_channel: str, limits: dict[str, tuple],
                 epsilon_mm: float):
        self.tracking, self.link, self.start = tracking, endpoint, start
        self.measurements = list(tracking.measurements) + [icp_channel]
        self.actuators = list(tracking.actuators)
        self.log_channels = list(tracking.log_channels)
        self.measurement_units = {**(getattr(tracking, "measurement_units", None) or {}),
                                  icp_channel: "mmHg"}
        self.references = dict(getattr(tracking, "references", None) or {})
        self.names = [f.name for f in fields(tracking.shape)]
        self.start_shape = replace(tracking.shape, **dict(zip(self.names, start_shape)))
        self.epsilon = epsilon_mm
        # the limited channels this controller reads: (index in y, min, max)
        self.limited = [(self.measurements.index(ch), lo, hi) for ch, (lo, hi) in limits.items()
                        if ch in self.measurements]
        self.icp = np.zeros(int(round(3.0 / tracking.dt)))
        self.n_icp = self.violations = self.beats = 0
        self.done = False
        tracking.on_period = self._on_period

    def reset(self, ctx) -> None:
        self.tracking.reset(ctx)
        self.tracking.shape, self.tracking.pending = self.start_shape, None
        self.n_icp = self.violations = self.beats = 0
        self.link.reply(self.start, fr.ACK)  # stepping starts: the host may wait for beats

    def step(self, t: float, y: np.ndarray, u: np.ndarray, log: np.ndarray) -> None:
        self.tracking.step(t, y[:-1], u, log)
        if self.n_icp < len(self.icp):
            self.icp[self.n_icp] = y[-1]
            self.n_icp += 1
        for i, lo, hi in self.limited:
            if (lo is not None and y[i] < lo) or (hi is not None and y[i] > hi):
                self.violations += 1
                break

    def _on_period(self, period: BeatView) -> None:
        p = self.icp[: self.n_icp].copy()
        mean, p2p = mean_and_p2p(p) if p.size >= 2 else (float("nan"), float("nan"))
        conv = float(period.convergence_mm)
        beat = fr.Beat(self.beats, period.start_s, period.end_s, conv, mean, p2p,
                       self.violations, bool(np.isfinite(conv) and conv < self.epsilon), tuple(p))
        self.n_icp = self.violations = 0
        self.beats += 1
        try:
            answer = self.link.request(fr.BEAT, fr.pack_beat(beat), fr.CMD)
            index, shape, done = fr.unpack_cmd(answer.payload)
        except (LinkError, ValueError) as exc:
            raise ControllerError(str(exc).splitlines()[0]) from None
        if len(shape) != len(self.names):
            raise ControllerError(f"link: CMD carries {len(shape)} pulse fields, the pulse has "
                                  f"{len(self.names)}")
        if list(shape) != shape_values(self.tracking.shape):
            self.tracking.request_shape(replace(self.tracking.shape, **dict(zip(self.names, shape))))
        if done:
            self.done = self.finished = True

    def summary(self) -> dict:
        return self.tracking.summary() | {"link": self.link.url.text, "beats_sent": self.beats,
                                          "link_stats": self.link.stats}


def check_pacing(loaded: Loaded, pacing: str | None) -> Loaded:
    """The scenario with `plant.pacing` set to `pacing` (None: as the scenario has it)."""
    if pacing is None:
        return loaded
    if pacing not in PACINGS:
        raise ConfigError(f"--pacing must be one of {', '.join(PACINGS)}, got '{pacing}'")
    return with_overrides(loaded, {"plant.pacing": pacing})


def serve(loaded: Loaded, listen: str, pacing: str | None = None, faults: Faults = Faults(),
          wait_s: float = 600.0, out_dir=None, say: Callable[[str], None] = lambda text: None) -> dict:
    """Serve one learning session on `listen`; returns the target run's summary."""
    url = parse_url(listen)
    if loaded.scenario.learning is not None:
        raise ConfigError(f"{loaded.source}: learning: the target runs the controller only; "
                          f"the learning section belongs to the host's scenario")
    loaded = check_pacing(loaded, pacing)
    icp = loaded.roles.require("icp", "bench serve")
    limits = {lim.channel: (lim.min, lim.max) for lim in loaded.scenario.limits.values()}
    transport = open_transport(url, listen=True)  # first: a host's HELLO waits in the socket
    if faults.any:
        transport = FaultyTransport(transport, faults, seed=loaded.scenario.seed)
    link = Endpoint(transport, url, "host")
    try:
        controller = make_controller(loaded, say)
        if controller is None:
            raise ConfigError(f"{loaded.source}: controller: the target needs a controller")
        tracking = learnable(getattr(controller, "inner", controller), "bench serve")
        say(f"bench serve: {loaded.scenario.name} waiting on {url.text}")
        hello = link.next_request({fr.HELLO}, timeout_s=wait_s)
        asked = fr.unpack_json(hello.payload)
        link.reply(hello, fr.INFO, fr.pack_json({
            "version": fr.VERSION, "scenario": loaded.scenario.name, "dt": tracking.dt,
            "shape_fields": [f.name for f in fields(tracking.shape)],
            "shape": shape_values(tracking.shape), "icp": icp}))
        start = link.next_request({fr.START})
        shape = fr.unpack_json(start.payload)["shape"]
        target = LinkTarget(tracking, link, start, shape, icp, limits,
                            float(asked.get("epsilon_mm", float("nan"))))
        say(f"bench serve: host connected; running {loaded.scenario.name}")
        try:
            summary = run_scenario(loaded, out_dir, controller=target, say=say)
        except RunFailed as exc:
            link.fail(str(exc).splitlines()[0])
            raise
        if not target.done:  # the run ended (its duration) before the host was done
            link.fail(f"the target's run ended at {summary.get('stop_reason', 'its duration')} "
                      f"before learning finished")
            raise RunFailed(f"{loaded.scenario.name}: failed: the run ended before the host "
                            f"finished learning", "failed", summary)
        try:
            link.request(fr.BYE, fr.pack_json({"status": summary["status"]}), fr.ACK)
        except LinkError:
            pass  # the host had its answer already; its leaving early is no failure here
        return summary
    finally:
        link.close()
