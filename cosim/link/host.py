"""The host side (`icpwb run SCENARIO --link URL`): the scenario's learner in its usual
loop, the tracking controller it drives replaced by `RemoteTracking`, a stand-in whose
beats come from the target over the link. The loop (the learner plug-in's, as `icpwb
run` attaches it) is not copied: it is fed each beat's ICP samples tick by tick and told
the beat ended, exactly as the master and the tracking controller do locally.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, fields, make_dataclass, replace
from pathlib import Path

import numpy as np

from icpwb.errors import ConfigError, RunFailed, WorkbenchError
from icpwb.cosim.config.scenario import Loaded
from icpwb.cosim.plugins import ControllerContext, PluginError
from icpwb.cosim.results.recorder import OutputError, Recorder
from icpwb.cosim.run.runner import git_revision, run_summary, versions, write_summary

from . import frame as fr
from .endpoint import Endpoint
from .transport import LinkError, open_transport, parse_url

CONNECT_S = 60.0  # the target may still be starting (imports, its controller's build)
STARTUP_S = 300.0  # the target loads its FMUs and builds its controller before it acks START


@dataclass
class _Beat:
    """The `BeatView` the loop is told at each trigger."""

    start_s: float
    end_s: float
    shape: object
    convergence_mm: float


class RemoteTracking:
    """The tracking controller as the learning loop sees it, its beats from the link:
    `shape`/`pending` follow the loop's requests, and the target applies them."""

    measurements: list[str] = []
    actuators: list[str] = []
    log_channels: list[tuple[str, str]] = []
    dt: float
    shape: object
    pending: object | None
    on_period: Callable | None

    def __init__(self, info: dict):
        names, values = info["shape_fields"], info["shape"]
        if len(names) != len(values) or not names:
            raise LinkError("link: the target's INFO has no usable pulse shape")
        cls = make_dataclass("LinkedPulse", [(n, float) for n in names], frozen=True)
        self.base = cls(*map(float, values))
        self.dt = float(info["dt"])
        self.shape, self.pending, self.on_period = self.base, None, None
        self.beats = self.violations = 0

    def reset(self, ctx) -> None:
        self.shape, self.pending = self.base, None
        self.beats = self.violations = 0

    def step(self, t, y, u, log) -> None:
        pass  # the target steps the real controller

    def request_shape(self, shape) -> None:
        self.pending = shape

    def trigger(self, beat: fr.Beat) -> None:
        """The beat ended on the target: tell the loop, then switch to the pending shape
        (the order of the tracking controller's own trigger)."""
        self.beats += 1
        self.violations += beat.violations
        if self.on_period is not None:
            self.on_period(_Beat(beat.start_s, beat.end_s, self.shape, beat.convergence_mm))
        if self.pending is not None:
            self.shape, self.pending = self.pending, None

    def summary(self) -> dict:
        return {"beats": self.beats, "limit_violation_ticks": self.violations}


def feed(loop, tracking: RemoteTracking, beat: fr.Beat, traces=None, logs=None) -> None:
    """One beat into the loop: its samples as the master's ticks, then the trigger. The
    samples and the loop's log channels go to the `traces` and `logs` streams (the run
    file's /traces and /controller) when given."""
    y = np.zeros(1)
    u = np.zeros(len(loop.actuators))
    for k, p in enumerate(beat.icp):
        t = beat.start_s + k * tracking.dt
        y[0] = p
        log = logs.row() if logs is not None else np.zeros(len(loop.log_channels) + 1)
        loop.step(t, y, u, log[1:])
        if logs is not None:
            log[0] = t
            if logs.commit():
                logs.write()
        if traces is not None:
            traces.row()[:] = (t, p)
            if traces.commit():
                traces.write()
    for stream in (traces, logs):
        if stream is not None:
            stream.write()
    tracking.trigger(beat)


def _shape_values(shape) -> tuple[float, ...]:
    return tuple(float(getattr(shape, f.name)) for f in fields(shape))


def run_link(loaded: Loaded, link_url: str, out_dir: Path | None = None,
             say: Callable[[str], None] | None = None) -> dict:
    """Learn over the link; returns the summary (summary.json beside run.h5), raises
    RunFailed when the link or the target fails (the finished iterations stay in
    /learning)."""
    url = parse_url(link_url)
    sc, sec = loaded.scenario, loaded.sections
    say = say or (lambda text: None)
    if sec.learner is None:
        raise ConfigError(f"{loaded.source}: link: the scenario has no learning section to run "
                          f"over the link")
    run_dir = ((Path(out_dir) if out_dir is not None else loaded.base_dir / sc.output.dir).resolve()
               / sc.name)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "summary.json").unlink(missing_ok=True)
    wall0 = time.perf_counter()
    status, error, recorder, loop, link, last_end = "failed", None, None, None, None, 0.0
    try:
        link = Endpoint(open_transport(url, listen=False), url, "target")
        say(f"link: connecting to {url.text}")
        eps = float(getattr(sec.learning, "epsilon_mm", float("nan")))
        info = fr.unpack_json(link.request(fr.HELLO, fr.pack_json(
            {"version": fr.VERSION, "scenario": sc.name, "epsilon_mm": eps}), fr.INFO,
            timeout_s=max(CONNECT_S, url.timeout_s)).payload)
        if info.get("version") != fr.VERSION:
            raise LinkError(f"link: the target speaks protocol {info.get('version')}, "
                            f"this host {fr.VERSION}")
        tracking = RemoteTracking(info)
        ctx = replace(loaded.context(say), period=tracking.dt)
        loop = sec.learner.attach(tracking, sec.learning, ctx)
        loop.reset(ControllerContext(tracking.dt, 0.0, sc.seed))
        recorder = Recorder(run_dir / "run.h5", {
            "scenario": loaded.text, "scenario_source": loaded.source, "scenario_name": sc.name,
            "scenario_sha256": loaded.digest(), "seed": sc.seed, "versions": versions(),
            "git_revision": git_revision(), "roles": dict(sc.roles),
            "controller_type": "link", "link": url.text, "target_scenario": info.get("scenario", ""),
        }, compress=sc.output.compress)
        loop.open_results(recorder)
        rows = int(np.ceil(3.0 / tracking.dt)) + 1  # the longest beat the loop judges
        traces = recorder.stream("traces", [("time", "s"), (info.get("icp", "icp"), "mmHg")], rows)
        logs = recorder.stream("controller", [("time", "s"), *loop.log_channels], rows)
        recorder.start()
        link.request(fr.START, fr.pack_json({"shape": list(_shape_values(tracking.shape))}),
                     fr.ACK, timeout_s=max(STARTUP_S, url.timeout_s))
        say(f"link: target {info.get('scenario')} running")
        while not loop.finished:
            req = link.next_request({fr.BEAT})
            beat = fr.unpack_beat(req.payload)
            if beat.end_s > sc.duration:
                raise LinkError(f"link: the target passed the scenario's duration {sc.duration} s "
                                f"before learning finished")
            feed(loop, tracking, beat, traces, logs)
            last_end = beat.end_s
            link.reply(req, fr.CMD, fr.pack_cmd(beat.index, _shape_values(tracking.shape),
                                                bool(loop.finished)))
        status = "complete"
        try:  # answer resent BEATs until the target says goodbye
            link.reply(link.next_request({fr.BYE}), fr.ACK)
        except LinkError:
            pass
    except KeyboardInterrupt:
        status, error = "interrupted", "interrupted by Ctrl-C"
    except (WorkbenchError, PluginError, OutputError, ValueError) as exc:
        if isinstance(exc, ConfigError) and recorder is None:
            raise
        status, error = "failed", str(exc).splitlines()[0]
    except OSError as exc:
        status, error = "failed", f"link {url.text}: {exc.strerror or exc}"
    finally:
        if link is not None:
            link.close()
        if recorder is not None:
            recorder.close(status, error, {"wall_time_s": time.perf_counter() - wall0})
    wall = time.perf_counter() - wall0
    blocks = loop.summary_blocks() if loop is not None else {}
    summary = run_summary(loaded, status, error, recorder.final if recorder is not None else None,
                          wall, blocks | {"sim_time_s": last_end})
    if loop is not None:
        summary["controller"] = loop.summary()
    if loop is not None:  # ticks the target measured a limited channel out of bounds
        summary["constraint_violations"]["target_ticks_out_of_limits"] = tracking.violations
    summary["link"] = {"url": url.text, **(link.stats if link is not None else {})}
    summary = write_summary(run_dir / "summary.json", summary)
    if status != "complete":
        raise RunFailed(f"{sc.name}: {status}: {error}", status, summary)
    return summary
