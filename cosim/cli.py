"""The icpwb command line.

Conventions shared by every subcommand:
- global options `--debug`, `--json`, `-q/--quiet`, `-v/--verbose`, given before or after
  the subcommand; `--version`;
- every error is one line on stderr starting with `icpwb: error:` (with `--debug`, the
  traceback before it); the exit code follows the error's base (icpwb.errors.exit_code):
  0 success, 1 failed, 2 a configuration or usage error, 130 interrupted;
- `--json` (run, batch, fmu build, fmu check, plugins, report, export-ssp): exactly one
  JSON object on stdout; everything else, including what child processes and FMU
  libraries print, goes to stderr. On an error the object is {"error", "exit_code"}.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import traceback
import warnings
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from icpwb import __version__
from icpwb.errors import (EXIT_CONFIG, EXIT_FAILED, EXIT_INTERRUPTED, ConfigError, WorkbenchError,
                          exit_code)
from icpwb.models_fmu.build import CATALOG, build_all, build_file
from icpwb.models_fmu.frontend import ModelError
from icpwb.cosim.fmi.check import check_fmu

from . import plugins
from icpwb.cosim.config.scenario import DEFAULT_SCENARIO, ScenarioError, load_scenario
from icpwb.cosim.run.progress import progress_bar, say

DEFAULT_SCENARIO_NAME = f"{DEFAULT_SCENARIO.parent.name}/{DEFAULT_SCENARIO.name}"


class Parser(argparse.ArgumentParser):
    """argparse with the workbench's one-line usage errors (`icpwb: error: ...`, exit 2)."""

    def error(self, message: str):
        self.exit(EXIT_CONFIG, f"icpwb: error: {message} (see {self.prog} --help)\n")


def _add_global_options(p: argparse.ArgumentParser, suppress: bool) -> None:
    """The options every command takes. On subcommands their default is SUPPRESS, so an
    option given before the subcommand is not reset by the subcommand's parser."""
    kw: dict[str, Any] = {"default": argparse.SUPPRESS} if suppress else {}
    taken = set(p._option_string_actions)  # a plug-in command may define one itself
    for flags, help_ in ((("--debug",), "show the traceback of an error"),
                         (("--json",), "print one JSON object on stdout (messages go to stderr)"),
                         (("-q", "--quiet"), "no progress bars or progress messages"),
                         (("-v", "--verbose"), "more detail: numpy warnings, the master loop, "
                                               "unit conversions")):
        if not taken & set(flags):
            p.add_argument(*flags, action="store_true", help=help_, **kw)


def _subparsers(p: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    """Every subcommand parser below `p`, nested ones (fmu build) included."""
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in dict.fromkeys(action.choices.values()):  # aliases share a parser
                yield child
                yield from _subparsers(child)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got '{text}'") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def emit(args: argparse.Namespace, obj: dict) -> None:
    """The command's JSON object (printed by `main` on the real stdout, once)."""
    args.json_result = obj


def _json_text(obj: dict) -> str:
    from icpwb.cosim.run.runner import strict_json  # non-finite values as null

    return json.dumps(strict_json(obj), allow_nan=False, default=str)


@contextmanager
def _stdout_to_stderr() -> Iterator[Any]:
    """Send what the command prints to stderr, at the file-descriptor level too (child
    processes, FMU libraries); yields the real stdout for the JSON object."""
    real = sys.stdout
    real.flush()
    try:
        saved = os.dup(1)
        os.dup2(2, 1)
    except OSError:  # no file descriptors to redirect (an embedding host): Python level only
        saved = None
    sys.stdout = sys.stderr
    try:
        yield real
    finally:
        sys.stdout.flush()
        sys.stdout = real
        if saved is not None:
            os.dup2(saved, 1)
            os.close(saved)


def _message(args: argparse.Namespace) -> Callable[[str], None]:
    """The printer of progress messages on stderr (silent with -q)."""
    if args.quiet:
        return lambda text: None
    return lambda text: print(text, file=sys.stderr, flush=True)


def _nan_for_null(d):
    """summary.json stores non-finite values as null; print them as nan."""
    if isinstance(d, dict):
        return {k: (float("nan") if v is None and k not in ("error", "run_file") else _nan_for_null(v))
                for k, v in d.items()}
    return d


def print_summary(s: dict, by: Iterable = (), verbose: bool = False) -> None:
    """The run's summary on stdout: the framework's lines, with those of the plug-ins
    `by` (their `summary_lines` hook) after its metrics; `verbose` adds the stepping
    loop and the unit conversions."""
    s = _nan_for_null(s)
    cv = s.get("constraint_violations") or {}
    timing = s.get("controller_timing_us") or {}
    icp = s.get("icp") or {}
    print(f"{s['scenario']}: {s['status']}  sim {s.get('sim_time_s', 0):.1f} s in "
          f"{s.get('wall_time_s', 0):.2f} s wall ({(s.get('real_time_factor') or 0):.1f}x real time)")
    if icp.get("beats"):
        print(f"  ICP per beat: mean {icp['beat_mean_mmHg']:.3f} mmHg, peak-to-peak "
              f"{icp['beat_p2p_mmHg']:.3f} mmHg over {icp['beats']} beats")
    tracking = s.get("tracking") or {}
    if "nrmse_pct" in tracking:
        print(f"  tracking: NRMSE {tracking['nrmse_pct']:.2f} %, max error {tracking['mate_mm']:.3f} mm")
    if timing.get("n"):
        print(f"  controller tick: p50 {timing['p50']:.1f} us, p99 {timing['p99']:.1f} us, "
              f"max {timing['max']:.1f} us")
    if _pacing_line(s):
        print(f"  {_pacing_line(s)}")
    for plugin in by:
        hook = getattr(plugin, "summary_lines", None)
        try:  # a plug-in's bug must not turn a complete run into a failed command
            lines = list(hook(s)) if hook is not None else []
        except Exception as exc:
            lines = [f"warning: {type(plugin).__name__}.summary_lines raised "
                     f"{type(exc).__name__}: {exc}".splitlines()[0]]
        for line in lines:
            print(f"  {line}")
    print("  constraint violations: " + ", ".join(f"{k} {'n/a' if v != v else v}"
                                                  for k, v in cv.items()))
    if verbose and s.get("master_loop"):
        reason = s.get("master_loop_reason")
        print(f"  master loop: {s['master_loop']}" + (f" ({reason})" if reason else ""))
    if verbose:
        for conversion in s.get("unit_conversions") or []:
            print(f"  unit conversion: {conversion}")
    for w in s.get("warnings") or []:
        print(f"  warning: {w}")
    print(f"  run file: {s.get('run_file')}")


def _pacing_line(s: dict) -> str | None:
    """The real-time pacing line of a summary (None for an unpaced run)."""
    late = (s.get("controller") or {}).get("lateness_us") or {}
    if not late.get("n"):
        return None
    paced = (s.get("pacing") or {}).get("paced_wall_s")
    return (f"real-time pacing: tick lateness p50 {late['p50']:.0f} us, p99 {late['p99']:.0f} us, "
            f"max {late['max']:.0f} us, {late['overruns']} overruns of {late['n']} ticks"
            + (f"; paced {paced:.3f} s wall" if paced is not None else ""))


def _run_progress(args: argparse.Namespace, total: float, desc: str):
    """(close, update) of a progress bar over simulated time; nothing with -q."""
    if args.quiet:
        return (lambda: None), None
    bar, update = progress_bar(total, desc)
    return bar.close, update


def cmd_run(args) -> int:
    from icpwb.cosim.run.runner import RunFailed, with_overrides, with_seed
    from icpwb.cosim.run.supervisor import run_supervised

    if args.no_python:  # the environment carries it into the run's own process
        os.environ[plugins.NO_PYTHON] = "1"
    loaded = load_scenario(args.scenario or DEFAULT_SCENARIO)
    if loaded.sweep_points > 1:  # counted, not expanded: a huge sweep is refused at once
        raise ScenarioError(f"{loaded.source}: has a sweep of {loaded.sweep_points} runs; use 'icpwb batch'")
    loaded = with_overrides(with_seed(loaded.expand()[0][1], args.seed), _run_overrides(args))
    sections = loaded.sections
    by = [p for p in (sections.controller, sections.learner) if p is not None]
    close, update = _run_progress(args, loaded.scenario.duration, loaded.scenario.name)
    code, error = 0, None
    link = args.link or loaded.scenario.link
    try:
        if link:
            summary = _run_over_link(args, loaded, link)
        else:
            summary = run_supervised(loaded, Path(args.out) if args.out else None, progress=update,
                                     say=None if args.quiet else say,
                                     env={"ICPWB_DEBUG": "1"} if args.debug else None)
    except RunFailed as exc:
        summary, code, error = exc.summary, exit_code(exc), exc
    finally:
        close()
    if args.json:
        emit(args, summary)
    else:
        print_summary(summary, by, verbose=args.verbose)
    if error is not None:
        print(f"icpwb: error: {error}", file=sys.stderr)
    return code


def _run_overrides(args: argparse.Namespace) -> dict:
    """Scenario fields `icpwb run` options set: --duration, --realtime."""
    out: dict = {}
    if args.duration is not None:
        out["duration"] = args.duration
    if args.realtime:
        out["plant.pacing"] = "realtime"
    return out


def _run_over_link(args, loaded, link: str) -> dict:
    """The learner here, the controller and plant on the target at `link` (docs/link.md)."""
    from icpwb.cosim.link.host import run_link

    return run_link(loaded, link, Path(args.out) if args.out else None,
                    say=None if args.quiet else say)


def cmd_bench_serve(args) -> int:
    """The target side of a link: the scenario's controller and plant, its pulse set by
    the host (one learning session, then exit)."""
    from icpwb.cosim.link.target import serve
    from icpwb.cosim.link.transport import Faults
    from icpwb.cosim.run.runner import RunFailed

    faults = Faults(drop=args.drop, corrupt=args.corrupt, delay_ms=args.delay)
    loaded = load_scenario(args.scenario)
    try:
        summary = serve(loaded, args.listen, args.pacing, faults, args.wait,
                        Path(args.out) if args.out else None, say=None if args.quiet else say)
    except RunFailed as exc:
        if args.json:
            emit(args, exc.summary)
        print(f"icpwb: error: {exc}", file=sys.stderr)
        return exit_code(exc)
    if args.json:
        emit(args, summary)
    else:
        print(f"{summary['scenario']}: {summary['status']}, {summary.get('sim_time_s', 0.0):.1f} s "
              f"simulated; run file: {summary.get('run_file')}")
    return 0


def cmd_batch(args) -> int:
    from icpwb.cosim.run.batch import plan, run_batch
    from icpwb.cosim.run.progress import BatchBar

    items = plan([Path(p) for p in args.scenarios], Path(args.out) if args.out else None)
    bar = BatchBar(sum(i.duration for i in items), len(items))

    def on_result(res):
        bar.run_ended(res.status)
        if res.status not in ("complete", "skipped"):
            bar.write(f"{res.name}: {res.status}: {res.error}")

    try:
        results = run_batch(items, jobs=args.jobs, executor=args.executor, address=args.address,
                            on_result=on_result, force=args.force, progress=bar.update)
    finally:
        bar.close()
    print(f"{'run':<48} {'status':<12} {'sim s':>7} {'wall s':>8} {'x real':>7}")
    for r in results:
        s = r.summary
        print(f"{r.name:<48} {r.status:<12} {s.get('sim_time_s', 0) or 0:>7.1f} "
              f"{s.get('wall_time_s', 0) or 0:>8.2f} {s.get('real_time_factor') or 0:>7.1f}")
    if args.json:  # the table above went to stderr
        emit(args, {"runs": [{"name": r.name, "status": r.status, "error": r.error, **r.summary}
                             for r in results]})
    bad = [r for r in results if r.status not in ("complete", "skipped")]
    print(f"{len(results) - len(bad)} of {len(results)} runs complete"
          + (f", {sum(r.status == 'skipped' for r in results)} skipped as already complete"
             if any(r.status == "skipped" for r in results) else ""))
    for folder in dict.fromkeys(str(Path(i.out_dir).resolve()) for i in items):
        print(f"batch index: {Path(folder) / 'batch.csv'}")
    if bad:
        print(f"icpwb: error: {len(bad)} run(s) did not complete: "
              + ", ".join(r.name for r in bad), file=sys.stderr)
        stopped = any(r.status in ("interrupted", "cancelled") for r in bad)
        return EXIT_INTERRUPTED if stopped else EXIT_FAILED
    return 0


def cmd_plugins(args) -> int:
    """List what is registered: controllers, learners, reports, commands."""
    groups = {g: plugins.available(g) for g in
              (plugins.CONTROLLERS, plugins.LEARNERS, plugins.REPORTS, plugins.COMMANDS)}
    if args.json:
        emit(args, groups)
        return 0
    for group, names in groups.items():
        print(f"{group}: {', '.join(names) or '(none)'}")
    return 0


def cmd_report(args) -> int:
    from icpwb.cosim.results.report import make_report

    made = make_report([Path(r) for r in args.run], Path(args.out) if args.out else None,
                       t0=args.t0, t1=args.t1)
    if args.json:
        emit(args, {"files": [str(p) for p in made]})
        return 0
    for p in made:
        print(p)
    return 0


def cmd_watch(args) -> int:
    """`icpwb watch RUN.h5`: ICP, position and reference of a run, refreshed once a second."""
    from icpwb.cosim.results.watch import title_of, watch

    frame = watch(Path(args.run), Path(args.out) if args.out else None, once=args.once,
                  window_s=args.window, say=None if args.quiet or args.once else _message(args))
    print(title_of(frame).replace("\n", "; "))
    if args.out:
        print(args.out)
    return 0


def cmd_fmu_build(args) -> int:
    """A user's Modelica file through the FMU cache (copied to --out when given), or the
    built-in catalogue exported into --out (default ./fmus); the FMUs' paths on stdout."""
    log = _message(args)
    if args.file:
        if args.force:
            raise ModelError("--force: builds of a .mo file are cached by content (sources, "
                             "toolchain, compiler); a changed source builds anew")
        if len(args.model or []) > 1:
            raise ModelError(f"{args.file}: one --model per file, got {', '.join(args.model)}")
        fmu = build_file(Path(args.file), (args.model or [None])[0],
                         Path(args.out) if args.out else None, log=log)
        built = {fmu.stem: fmu}
    else:
        built = build_all(Path(args.out or "fmus"), models=args.model or None, force=args.force,
                          log=log)
    if args.json:
        emit(args, {"fmus": {name: str(path) for name, path in built.items()}})
        return 0
    for path in built.values():
        print(path)
    return 0


def cmd_fmu_check(args) -> int:
    problems, table = check_fmu(Path(args.fmu))
    if args.json:
        emit(args, {"fmu": args.fmu, "valid": not problems, "problems": problems,
                    "table": table.splitlines()})
    for p in problems:
        print(f"icpwb: error: {args.fmu}: {p}", file=sys.stderr)
    if problems or args.json:
        return EXIT_FAILED if problems else 0
    print(table)
    print(f"{args.fmu}: valid (fmpy found no problems; it instantiates and takes a step)")
    return 0


def cmd_export_ssp(args) -> int:
    """The plant of a scenario as an .ssp file (icpwb.cosim.config.ssp)."""
    from icpwb.cosim.config.ssp import export_ssp

    loaded = load_scenario(args.scenario)
    out = Path(args.out) if args.out else Path(args.scenario).with_suffix(".ssp")
    written = export_ssp(loaded, out)
    if args.json:
        emit(args, {"ssp": str(written)})
        return 0
    print(written)
    return 0


def _add_watch_parser(sub) -> None:
    w = sub.add_parser("watch", help="a live plot of a run file (ICP, position, reference), "
                                     "refreshed once a second")
    w.add_argument("run", metavar="RUN.h5", help="a run file, running, finished or failed")
    w.add_argument("--out", metavar="PNG", help="write the figure to this PNG at each refresh "
                                                 "instead of opening a window")
    w.add_argument("--once", action="store_true", help="one snapshot (with --out), then return")
    w.add_argument("--window", type=float, default=10.0,
                   help="seconds of simulated time shown, the latest (0: the whole run; default 10)")
    w.set_defaults(func=cmd_watch)


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a probability, got '{text}'") from None
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1), got {value}")
    return value


def _add_bench_parser(sub) -> None:
    bench = sub.add_parser("bench", help="the bench's target side").add_subparsers(
        dest="bench_command", required=True, metavar="COMMAND")
    serve = bench.add_parser("serve", help="run a scenario's controller and plant for a host "
                                           "that learns over a link (docs/link.md)")
    serve.add_argument("scenario", help="the target's scenario (a controller, no learning section)")
    serve.add_argument("--listen", required=True, metavar="URL",
                       help="udp://HOST:PORT or serial:///dev/X?baud=115200")
    serve.add_argument("--pacing", choices=["none", "realtime"],
                       help="none: as fast as the link allows (lockstep); default: plant.pacing")
    serve.add_argument("--drop", type=_probability, default=0.0, metavar="P",
                       help="drop each frame sent or received with probability P")
    serve.add_argument("--corrupt", type=_probability, default=0.0, metavar="P",
                       help="flip a bit in each frame sent or received with probability P")
    serve.add_argument("--delay", type=float, default=0.0, metavar="MS",
                       help="send each frame MS milliseconds late")
    serve.add_argument("--wait", type=float, default=600.0, metavar="S",
                       help="seconds to wait for the host (default 600)")
    serve.add_argument("--out", help="output folder (default: the scenario's output.dir)")
    serve.set_defaults(func=cmd_bench_serve)


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="icpwb", description="ICP waveform workbench")
    p.add_argument("--version", action="version", version=f"icpwb {__version__}")
    _add_global_options(p, suppress=False)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser("run", help=f"run one scenario (default: {DEFAULT_SCENARIO_NAME})")
    run.add_argument("scenario", nargs="?", help=f"scenario YAML (default: {DEFAULT_SCENARIO_NAME})")
    run.add_argument("--out", help="output folder (default: the scenario's output.dir)")
    run.add_argument("--seed", type=int, help="override the scenario's seed")
    run.add_argument("--duration", type=float, help="override the scenario's duration [s]")
    run.add_argument("--realtime", action="store_true",
                     help="pace the run to the wall clock (plant.pacing: realtime)")
    run.add_argument("--no-python", action="store_true",
                     help="refuse a scenario that names Python code (controller type: python), "
                          "for scenario folders you do not trust (as ICPWB_NO_PYTHON=1)")
    run.add_argument("--link", metavar="URL",
                     help="learn here, with the controller and plant on the target serving URL "
                          "(udp://HOST:PORT or serial:///dev/X?baud=115200; docs/link.md); "
                          "overrides the scenario's link")
    run.set_defaults(func=cmd_run)
    _add_bench_parser(sub)

    batch = sub.add_parser("batch", help="run scenario files and their sweeps")
    batch.add_argument("scenarios", nargs="+")
    batch.add_argument("--jobs", type=_positive_int, default=1, help="parallel local processes (at least 1)")
    batch.add_argument("--executor", choices=["local", "dask"], default="local")
    batch.add_argument("--address", help="Dask scheduler address, e.g. tcp://host:8786")
    batch.add_argument("--out", help="output folder (default: each scenario's output.dir); "
                                     "it gets batch.csv and batch.json, one row per run")
    batch.add_argument("--force", action="store_true",
                       help="rerun runs that are complete (default: skip them)")
    batch.set_defaults(func=cmd_batch)

    rep = sub.add_parser("report", help="figures and tables of a run file, of several side by side, "
                                        "or of a batch folder")
    rep.add_argument("run", nargs="+", help="RUN.h5; several: an ICP overlay, Fig. 3 and Table II; "
                                            "a batch folder: its metrics against the swept values")
    rep.add_argument("--t0", type=float, help="start of the time window [s] (default: the run's start)")
    rep.add_argument("--t1", type=float, help="end of the time window [s] (default: the run's end)")
    rep.add_argument("--out", help="output folder (default: <run folder>/report, ../comparison, "
                                   "or <batch folder>/report)")
    rep.set_defaults(func=cmd_report)

    _add_watch_parser(sub)
    fmu = sub.add_parser("fmu", help="build or check FMUs").add_subparsers(
        dest="fmu_cmd", required=True, metavar="COMMAND")
    b = fmu.add_parser("build", help="compile a Modelica file, or the built-in models, into "
                                     "FMI 2.0 CS FMUs",
                       description="With FILE.mo: its model (--model, default the file's name; "
                                   "the classes it extends are found in its folder) is built "
                                   "once into the per-user FMU cache and copied to --out when "
                                   "given. Without: the built-in models are exported into --out "
                                   "(default ./fmus). The FMUs' paths are printed on stdout.")
    b.add_argument("file", nargs="?", metavar="FILE.mo", help="a Modelica file (default: the "
                                                              "built-in models)")
    b.add_argument("--out", help="output folder (default: the FMU cache for FILE.mo, "
                                 "./fmus for the built-in models)")
    b.add_argument("--model", action="append",
                   help="with FILE.mo: the model to build (default: the file's name); without: "
                        f"build only this built-in model, repeatable ({', '.join(s.name for s in CATALOG)})")
    b.add_argument("--force", action="store_true", help="rebuild the built-in models even if up "
                                                        "to date")
    b.set_defaults(func=cmd_fmu_build)
    c = fmu.add_parser("check", help="validate an FMU with fmpy and say what the master can do with it")
    c.add_argument("fmu")
    c.set_defaults(func=cmd_fmu_check)

    ex = sub.add_parser("export-ssp", help="write the plant of a scenario as an SSP file")
    ex.add_argument("scenario", help="scenario YAML")
    ex.add_argument("--out", help="the .ssp file (default: the scenario's name with .ssp)")
    ex.set_defaults(func=cmd_export_ssp)

    pl = sub.add_parser("plugins", help="list the registered controllers, learners, reports, commands")
    pl.set_defaults(func=cmd_plugins)
    for parser in (run, batch, rep, b, c, ex, pl):
        parser.set_defaults(json_ok=True)
    for add_command in plugins.commands():  # e.g. `identify`, from the control package
        add_command(sub)
    for child in _subparsers(p):
        _add_global_options(child, suppress=True)
    return p


class ArgumentsError(ConfigError):
    """Options that cannot go together (a usage error, exit 2)."""


def main(argv: list[str] | None = None) -> int:
    """`icpwb ...`: the exit code of the command (a usage error exits 2 from argparse)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = None
    try:
        args = build_parser().parse_args(argv)  # a usage error: one line, exit 2 (Parser.error)
        if args.quiet and args.verbose:
            raise ArgumentsError("-q/--quiet and -v/--verbose: choose one")
        if args.json and not getattr(args, "json_ok", False):
            raise ArgumentsError(f"--json: '{args.command}' has no JSON output")
        if not (args.debug or args.verbose):  # numpy's warnings would precede the one-line error
            warnings.simplefilter("ignore", RuntimeWarning)
        if not args.json:
            return args.func(args)
        with _stdout_to_stderr() as stdout:
            code = _run_command(args)
        print(_json_text(args.json_result), file=stdout, flush=True)
        return code
    except (Exception, KeyboardInterrupt) as exc:
        return _report_error(exc, debug="--debug" in argv if args is None else args.debug)


def _run_command(args: argparse.Namespace) -> int:
    """The command with --json: its object, or {"error", "exit_code"} when it raised."""
    try:
        code = args.func(args)
    except (Exception, KeyboardInterrupt) as exc:
        code = _report_error(exc, debug=args.debug)
        args.json_result = {"error": _error_text(exc), "exit_code": code}
    if getattr(args, "json_result", None) is None:
        args.json_result = {"exit_code": code}
    return code


def _error_text(exc: BaseException) -> str:
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted"
    text = str(exc).splitlines()[0] if str(exc) else ""
    label = "" if isinstance(exc, (WorkbenchError, OSError, ValueError)) else f"{type(exc).__name__}: "
    return f"{label}{text}"


def _report_error(exc: BaseException, debug: bool) -> int:
    """One line on stderr (the traceback first with --debug); the exit code of `exc`."""
    if debug:
        traceback.print_exception(exc)
    if isinstance(exc, KeyboardInterrupt):
        print("icpwb: interrupted", file=sys.stderr)
    else:
        print(f"icpwb: error: {_error_text(exc)}", file=sys.stderr)
    return exit_code(exc)


if __name__ == "__main__":
    sys.exit(main())
