"""icpwb's master against libcosim (Open Simulation Platform, via libcosimpy) on the same FMUs.

Each case is a plant of FMI 2.0 Co-Simulation FMUs with constant inputs and parameters,
stepped over the same simulated time at the same communication step, in one process,
R interleaved repetitions (the engine that goes first alternates), by:

1. icpwb: `Master.run` (initialisation, stepping loop, the case's channels into an HDF5
   run file), the stepping loop the master picks (compiled when it covers the plant);
2. libcosim: `CosimExecution.from_step_size` with the same slaves, connections and start
   values, a time-series observer on the same channels, `execution.step(B)` until the end.

FMU loading (unzipping, instantiation) is outside both timings. Wall time per step is
measured per block of B steps, B = the steps in 50 ms simulated (icpwb's master runs its
compiled loop in such blocks between two Python events; libcosim gets the same blocks):
each step is given its block's wall time / the block's steps, the first block of each run
left out (it holds the initialisation). icpwb's blocks end early where a trace block
fills (1 s of rows), so their lengths vary. The report gives the median and p99 of
those over every step of every repetition, the median over repetitions of the whole
run's wall per step and of the first block's wall (both with the initialisation), and
the ratios icpwb / libcosim.

Traces: every recorded channel of the last repetition, icpwb's run file against
libcosim's observer, sample by sample on the same time grid; the largest absolute
difference is printed. libcosim's fixed-step algorithm is a Jacobi step: every FMU steps
from the outputs the others had at the start of the step. icpwb steps FMUs in the
plant's order (Gauss-Seidel): an input whose source is stepped earlier sees the output
of the same step. A case in which every connection runs from an FMU stepped later to one
stepped earlier is a Jacobi step in both engines, and the traces must agree to round-off
(relative 1e-9 of the channel's largest value, checked). In the others the difference
is the coupling scheme's, which shrinks with h, and is shown, not checked; there a third
trace, untimed, checks that libcosim's is the Jacobi step's: fmpy FMU2Slaves driven
as libcosim's fixed-step algorithm drives its slaves (`jacobi_loop`), which must agree
with libcosim to round-off. A failed check prints FAILED and ends with exit status 1.
Round-off remains where an FMU uses the time: libcosim counts it in integer nanoseconds
and hands the FMU (k * h in ns) / 10^9, icpwb k*h, which differ in the last bit at some
steps.

libcosim's fixed-step algorithm steps its simulators in parallel on a thread pool; the
report gives the threads its execution started. Its FMI Library logs
"Start attribute is required ..." for the Reference FMUs' independent `time` variable,
and skips Feedthrough's Enumeration variables; both load and run.

The cases:
- Reference FMUs committed under tests/data/reference_fmus/fmi2 (Stair alone; Stair ->
  Feedthrough, Integer connection), 8.5 s at most (Stair ends its simulation at 9 s);
- with --reference-src (a clone or mirror of modelica/Reference-FMUs): BouncingBall,
  VanDerPol and Dahlquist alone, built by scripts/build_reference_fmus.sh into a scratch
  folder;
- the built-in plant FMUs (icpwb.models_fmu.build): Phantom -> Balloon -> Motor as a
  feed-forward chain (ICP into the balloon's line, its load force into the motor)
  stepped Motor, Balloon, Phantom (a Jacobi step in icpwb too);
  Balloon <-> Phantom as in scenarios/plant_only.yaml; the three-FMU plant of
  scenarios/tracking_pid.yaml with the motor current held constant.

`--json` prints one JSON object on stdout (the report goes to stderr), `--json PATH`
writes it to PATH. Needs libcosimpy (the `bench` extra: pip install -e '.[bench]').

    python benchmarks/peer_libcosim.py [--duration S] [--step H] [--repeats R]
                                       [--reference-src DIR] [--only NAME,...] [--json [PATH]]
"""
from __future__ import annotations

import argparse
import contextlib
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

import h5py
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from master_overhead import emit_json  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "tests" / "data" / "reference_fmus"
BUILD_REFERENCE = ROOT / "scripts" / "build_reference_fmus.sh"
BUILT_REFERENCE = ("BouncingBall", "VanDerPol", "Dahlquist")
BLOCK_S = 0.05  # simulated seconds per timed block: icpwb's stop-flag poll period
# |icpwb - libcosim| allowed on a same-scheme case, relative to the channel's largest |value|
ROUND_OFF = 1e-9


@dataclass(frozen=True)
class Case:
    """A plant both engines run: FMUs in icpwb's stepping order, connections 'A.x -> B.y',
    constant inputs and parameters ('A.x': value), the channels compared."""

    name: str
    fmus: dict[str, Path]
    connections: tuple[str, ...]
    inputs: dict[str, float]
    parameters: dict[str, float]
    record: tuple[str, ...]
    max_duration: float | None = None

    @property
    def links(self) -> list[tuple[str, str, str, str]]:
        """(source FMU, output, destination FMU, input) of each connection."""
        out = []
        for c in self.connections:
            src, dst = (s.strip() for s in c.split("->"))
            out.append((*src.split("."), *dst.split(".")))
        return out

    @property
    def jacobi(self) -> bool:
        """True when icpwb's Gauss-Seidel order makes every input see the previous step's
        output, as libcosim's fixed step does: every source stepped after its destination."""
        order = list(self.fmus)
        return all(order.index(s) > order.index(d) for s, _, d, _ in self.links)


@dataclass
class Timing:
    """One engine's timings on one case, over the repetitions."""

    block_us: list[float] = field(default_factory=list)  # per step: its block's mean
    run_us: list[float] = field(default_factory=list)  # whole run per step, one per repetition
    first_ms: list[float] = field(default_factory=list)  # the untimed first block, one per repetition

    def summary(self) -> dict[str, float]:
        us = np.asarray(self.block_us)
        return {"median_us_per_step": float(np.median(us)),
                "p99_us_per_step": float(np.percentile(us, 99, method="inverted_cdf")),
                "run_median_us_per_step": statistics.median(self.run_us),
                "first_block_median_ms": statistics.median(self.first_ms)}


@dataclass
class Run:
    """One run's wall per step of each timed block, whole-run wall, the first block's wall
    (from the start of the run: initialisation included), and traces by channel."""

    block_us: list[float]  # each step after the first block: its block's wall / its steps
    first_s: float
    run_s: float
    time: np.ndarray
    traces: dict[str, np.ndarray]
    threads: int | None = None  # threads the engine started (libcosim's worker pool)


def threads() -> int | None:
    """This process's thread count (Linux), else None."""
    task = Path("/proc/self/task")
    return len(os.listdir(task)) if task.is_dir() else None


# ---------------------------------------------------------------- libcosim
def require_libcosim():
    """The libcosimpy modules, or a one-line exit naming the missing package."""
    try:
        from libcosimpy import CosimExecution, CosimLogging, CosimObserver, CosimSlave
        from libcosimpy.CosimEnums import CosimVariableType
    except ImportError as exc:
        raise SystemExit(f"peer_libcosim.py needs the package libcosimpy, which does not import "
                         f"({exc}): pip install libcosimpy (or pip install -e '.[bench]')") from None
    CosimLogging.log_output_level(CosimLogging.CosimLogLevel.WARNING)
    return CosimExecution.CosimExecution, CosimSlave.CosimLocalSlave, CosimObserver.CosimObserver, \
        CosimVariableType


def run_libcosim(case: Case, h: float, n: int, block: int) -> Run:
    """The case in libcosim: slaves, connections, start values, a time-series observer on
    case.record, then execution.step(block) until n steps are done."""
    Execution, LocalSlave, Observer, VarType = require_libcosim()
    h_ns = round(h * 1e9)
    before = threads()
    ex = Execution.from_step_size(h_ns)
    pool = None if before is None else threads() - before
    slaves = [LocalSlave(fmu_path=str(p), instance_name=name) for name, p in case.fmus.items()]
    index = {name: ex.add_local_slave(s) for name, s in zip(case.fmus, slaves)}
    if min(index.values()) < 0:
        raise RuntimeError(f"libcosim could not load the FMUs of {case.name}")
    var = {name: {v.name.decode(): (v.reference, VarType(v.type)) for v in ex.slave_variables(i)}
           for name, i in index.items()}

    def ref(channel: str) -> tuple[int, int, object]:
        unit, v = channel.split(".", 1)
        if v not in var[unit]:
            raise KeyError(f"{case.name}: {unit} has no variable {v}")
        return (index[unit], *var[unit][v])

    for s, o, d, i in case.links:
        (si, so, ty), (di, dv, _) = ref(f"{s}.{o}"), ref(f"{d}.{i}")
        if ty == VarType.INTEGER:  # libcosimpy 0.0.6's connect_integer_variables names a
            # missing attribute; call the C function it wraps
            done = ex._CosimExecution__connect_int_variables(ex._CosimExecution__ptr, si, so, di, dv)
        else:
            done = ex.connect_real_variables(si, so, di, dv)
        if done != 0:
            raise RuntimeError(f"libcosim refused the connection {s}.{o} -> {d}.{i}")
    for channel, value in (case.inputs | case.parameters).items():
        si, vr, ty = ref(channel)
        ok = (ex.integer_initial_value(si, vr, int(value)) if ty == VarType.INTEGER
              else ex.real_initial_value(si, vr, float(value)))
        if not ok:
            raise RuntimeError(f"libcosim refused the start value {channel} = {value}")
    obs = Observer.create_time_series(buffer_size=n + 2)
    ex.add_observer(obs)
    for channel in case.record:
        si, vr, ty = ref(channel)
        obs.start_time_series(si, vr, ty)
    blocks, step, perf = [], ex.step, time.perf_counter
    t_start = perf()
    for k in range(0, n, block):
        t0 = perf()
        m = min(block, n - k)
        if not step(m):
            raise RuntimeError(f"libcosim failed to step {case.name} at t={k * h:g} s")
        if k == 0:
            first_s = perf() - t_start
        else:
            blocks += [(perf() - t0) / m * 1e6] * m
    run_s = perf() - t_start
    traces, grid = {}, None
    for channel in case.record:
        si, vr, ty = ref(channel)
        t_ns, values = observed(obs, si, vr, ty == VarType.INTEGER, n)
        traces[channel] = values
        grid = t_ns
    return Run(blocks, first_s, run_s, np.asarray(grid, float) * 1e-9, traces, pool)


def observed(obs, slave: int, vr: int, integer: bool, n: int) -> tuple[list[int], np.ndarray]:
    """Samples 0..n of one observed variable: (times in ns, values).

    libcosimpy 0.0.6 trims its sample arrays by the count of step numbers equal to 0 (its
    marker of an unfilled slot), which also drops one real sample when step 0 is asked
    for: step 0 comes from a call for steps 0 and 1, the rest from a call starting at 1."""
    get = obs.time_series_integer_samples if integer else obs.time_series_real_samples
    t0, s0, v0 = get(slave, vr, 0, 2)
    t1, s1, v1 = get(slave, vr, 1, n)
    steps = list(s0) + list(s1)
    if steps != list(range(n + 1)):
        raise RuntimeError(f"libcosim's observer returned steps {steps[:3]}...{steps[-3:]}, "
                           f"not 0..{n}")
    return list(t0) + list(t1), np.asarray(list(v0) + list(v1), float)


# ---------------------------------------------------------------- libcosim's step, written out
def jacobi_loop(case: Case, h: float, n: int, work: Path) -> dict[str, np.ndarray]:
    """case.record over steps 0..n from fmpy FMU2Slaves driven as libcosim's fixed-step
    algorithm drives its slaves (Real variables only): start values, setupExperiment and
    enterInitializationMode; as many initialisation iterations (set the pending inputs,
    read the outputs into the connected inputs' pending values) as there are FMUs;
    exitInitializationMode; then per step: set the pending inputs, doStep every FMU, read
    the outputs into the pending values."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    slaves, vr = {}, {}
    try:
        for name, path in case.fmus.items():
            md = read_model_description(str(path))
            vr[name] = {v.name: v.valueReference for v in md.modelVariables if v.type == "Real"}
            s = FMU2Slave(guid=md.guid, modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name,
                          unzipDirectory=extract(str(path), unzipdir=tempfile.mkdtemp(dir=work)))
            s.instantiate()
            slaves[name] = s

        def ref(channel: str) -> tuple[FMU2Slave, list[int]]:
            unit, var = channel.split(".", 1)
            if var not in vr[unit]:
                raise KeyError(f"{case.name}: {unit} has no Real variable {var}")
            return slaves[unit], [vr[unit][var]]

        for channel, value in (case.inputs | case.parameters).items():
            s, r = ref(channel)
            s.setReal(r, [float(value)])
        links = [(ref(f"{a}.{o}"), ref(f"{b}.{i}")) for a, o, b, i in case.links]
        pending: list[float | None] = [None] * len(links)

        def set_pending() -> None:
            for ((_, _), (s, r)), v in zip(links, pending):
                if v is not None:
                    s.setReal(r, [v])

        def transfer() -> None:
            for j, ((s, r), _) in enumerate(links):
                pending[j] = s.getReal(r)[0]

        for s in slaves.values():
            s.setupExperiment(startTime=0.0)
            s.enterInitializationMode()
        for _ in slaves:
            set_pending()
            transfer()
        for s in slaves.values():
            s.exitInitializationMode()
        rec = [ref(c) for c in case.record]
        out = np.empty((n + 1, len(rec)))
        out[0] = [s.getReal(r)[0] for s, r in rec]
        for k in range(n):
            set_pending()
            for s in slaves.values():
                s.doStep(k * h, h)
            transfer()
            out[k + 1] = [s.getReal(r)[0] for s, r in rec]
        return {c: out[:, j] for j, c in enumerate(case.record)}
    finally:
        for s in slaves.values():
            s.terminate()
            s.freeInstance()


# ---------------------------------------------------------------- icpwb
def scenario(case: Case, duration: float, h: float) -> dict:
    """The case as a scenario mapping for icpwb.cosim.config.scenario.parse_scenario."""
    fmus = {}
    for name, path in case.fmus.items():
        params = {k.split(".", 1)[1]: v for k, v in case.parameters.items() if k.split(".")[0] == name}
        fmus[name] = {"path": str(path), "interface": "cs"} | ({"parameters": params} if params else {})
    return {"name": "peer_libcosim", "duration": duration, "seed": 1,
            "plant": {"communication_step": h, "fmus": fmus, "connections": list(case.connections),
                      "inputs": dict(case.inputs), "record": list(case.record)},
            "controller": {"type": "none"}}


class _TimedStepper:
    """The master's stepper, with the wall clock read at the start of each of its calls."""

    def __init__(self, inner, marks: list[tuple[float, int]]):
        self._inner, self._marks = inner, marks

    def __getattr__(self, name: str):
        return getattr(self._inner, name)

    def run(self, k0: int, k1: int) -> tuple[int, bool]:
        self._marks.append((time.perf_counter(), k0))
        return self._inner.run(k0, k1)


def run_icpwb(loaded, run_file: Path, n: int) -> tuple[Run, str]:
    """The case in icpwb's Master.run; (the run, the stepping loop used).

    A block is the time from one stepper call to the next (the stepping, the Python events
    and trace-block writes between): its wall / its steps."""
    from icpwb.cosim.results.recorder import Recorder
    from icpwb.cosim.step.master import Master

    master = Master(loaded, None)
    marks: list[tuple[float, int]] = []
    make_stepper = master._stepper
    master._stepper = lambda *a: _TimedStepper(make_stepper(*a), marks)
    recorder = Recorder(run_file, {})
    try:
        t0 = time.perf_counter()
        counters = master.run(recorder)
        t1 = time.perf_counter()
    finally:
        recorder.close("complete")
        master.close()
    if counters["stop_reason"] != "duration":
        raise RuntimeError(f"icpwb's run ended early: {counters}")
    marks.append((t1, n))
    # a block's mean for each of its steps: blocks cut short by a full trace block weigh less
    blocks = [x for (ta, ka), (tb, kb) in zip(marks[1:], marks[2:])
              for x in [(tb - ta) / (kb - ka) * 1e6] * (kb - ka)]
    first_s = marks[1][0] - t0
    with h5py.File(run_file, "r") as f:
        traces = {c: np.asarray(f["traces"][c][:], float) for c in loaded.scenario.plant.record}
        grid = f["traces/time"][:]
    run_file.unlink()
    return Run(blocks, first_s, t1 - t0, grid, traces), counters["master_loop"]


# ---------------------------------------------------------------- the cases
def reference_fmus(src: Path | None, work: Path) -> dict[str, Path]:
    """The committed FMI 2 Reference FMUs, and with `src` the BUILT_REFERENCE ones built
    into `work` by scripts/build_reference_fmus.sh."""
    fmus = {p.stem: p for p in sorted((REFERENCE / "fmi2").glob("*.fmu"))}
    if src is not None:
        commit = next(line.split(": ", 1)[1] for line in (REFERENCE / "PROVENANCE").read_text().splitlines()
                      if line.startswith("commit: "))
        out = work / "reference_fmus"
        env = os.environ | {"OUT": str(out), "FMUS_2": " ".join(BUILT_REFERENCE), "FMUS_3": ""}
        done = subprocess.run(["bash", str(BUILD_REFERENCE), str(src), commit], env=env,
                              capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(f"scripts/build_reference_fmus.sh failed on {src}: "
                             f"{(done.stderr.strip().splitlines() or ['?'])[-1]}")
        fmus |= {m: out / "fmi2" / f"{m}.fmu" for m in BUILT_REFERENCE}
    return fmus


def cases(ref: dict[str, Path], builtin: dict[str, Path]) -> list[Case]:
    """Every case, the Reference FMUs' first."""
    stair_cap = 8.5  # Stair sets terminateSimulation at its 9 s event
    out = [Case("Stair", {"Stair": ref["Stair"]}, (), {}, {}, ("Stair.counter",), stair_cap),
           Case("Stair -> Feedthrough", {"Feedthrough": ref["Feedthrough"], "Stair": ref["Stair"]},
                ("Stair.counter -> Feedthrough.Int32_input",),
                {"Feedthrough.Float64_continuous_input": 0.25}, {},
                ("Stair.counter", "Feedthrough.Int32_output", "Feedthrough.Float64_continuous_output"),
                stair_cap)]
    built = {"BouncingBall": ("h", "v"), "VanDerPol": ("x0", "x1"), "Dahlquist": ("x",)}
    out += [Case(m, {m: ref[m]}, (), {}, {}, tuple(f"{m}.{v}" for v in outs))
            for m, outs in built.items() if m in ref]
    plant = {"Phantom.heart_rate": 60.0}
    out += [
        # The beating ICP through the balloon's line into the motor's load; the piston
        # held at 0.63 mm (the motor's position feeds nothing, so its drift is harmless).
        Case("Phantom -> Balloon -> Motor (feed-forward)",
             {"Motor": builtin["Motor"], "Balloon": builtin["Balloon"], "Phantom": builtin["Phantom"]},
             ("Phantom.icp -> Balloon.icp", "Balloon.load_force -> Motor.load_force"),
             {"Motor.current": 0.1137, "Balloon.position": 0.63, "Phantom.balloon_volume": 0.0}, plant,
             ("Phantom.icp", "Phantom.ecg", "Balloon.volume", "Balloon.load_force", "Motor.position",
              "Motor.velocity")),
        Case("Balloon <-> Phantom (plant_only.yaml)",
             {"Balloon": builtin["Balloon"], "Phantom": builtin["Phantom"]},
             ("Phantom.icp -> Balloon.icp", "Balloon.volume -> Phantom.balloon_volume"),
             {"Balloon.position": 0.63}, plant, ("Balloon.volume", "Phantom.icp", "Phantom.ecg")),
        Case("Motor <-> Balloon <-> Phantom (tracking_pid.yaml)",
             {"Motor": builtin["Motor"], "Balloon": builtin["Balloon"], "Phantom": builtin["Phantom"]},
             ("Balloon.load_force -> Motor.load_force", "Motor.position -> Balloon.position",
              "Phantom.icp -> Balloon.icp", "Balloon.volume -> Phantom.balloon_volume"),
             {"Motor.current": 0.1137}, plant,
             ("Motor.position", "Balloon.volume", "Balloon.load_force", "Phantom.icp", "Phantom.ecg")),
    ]
    return out


# ---------------------------------------------------------------- reporting
def differences(case: Case, a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict:
    """Largest |a - b| per channel of case.record; the worst relative to the channel's
    largest |b|, and whether that is round-off."""
    diff = {c: float(np.max(np.abs(a[c] - b[c]))) for c in case.record}
    scale = {c: float(np.max(np.abs(b[c]))) or 1.0 for c in case.record}
    worst = max(case.record, key=lambda c: diff[c] / scale[c])
    rel = diff[worst] / scale[worst]
    return {"max_abs_diff": diff, "worst_channel": worst, "worst_rel_diff": rel,
            "round_off": rel <= ROUND_OFF}


def compare(case: Case, a: Run, b: Run, jacobi: dict[str, np.ndarray] | None) -> dict:
    """icpwb's traces against libcosim's, over the common time grid, and libcosim's against
    the written-out Jacobi loop's where there is one; `checked`: what must be round-off."""
    if len(a.time) != len(b.time) or np.max(np.abs(a.time - b.time)) > 1e-9:
        raise RuntimeError(f"{case.name}: the engines' time grids differ "
                           f"({len(a.time)} and {len(b.time)} samples)")
    out = {"same_scheme": case.jacobi, "icpwb_vs_libcosim": differences(case, a.traces, b.traces)}
    if jacobi is not None:
        out["jacobi_loop_vs_libcosim"] = differences(case, jacobi, b.traces)
    out["checked"] = ["icpwb_vs_libcosim"] if case.jacobi else list(out)[2:]
    out["round_off_met"] = all(out[k]["round_off"] for k in out["checked"])
    return out


def select(todo: list[Case], wanted: list[str]) -> list[Case]:
    """The cases named in `wanted`, each by its name or a prefix of one name only."""
    picked = []
    for w in wanted:
        hits = [c for c in todo if c.name == w] or [c for c in todo if c.name.startswith(w)]
        if len(hits) != 1:
            raise SystemExit(f"--only: '{w}' names {'no' if not hits else 'more than one'} case of: "
                             + "; ".join(c.name for c in todo)
                             + f" ({', '.join(BUILT_REFERENCE)} need --reference-src)")
        picked += [c for c in hits if c not in picked]
    return [c for c in todo if c in picked]


def loadavg() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


@contextlib.contextmanager
def stdout_to_stderr():
    """File descriptor 1 onto 2 for the block: libcosim logs to the C library's stdout."""
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        with contextlib.redirect_stdout(sys.stderr):
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run (default 10)")
    ap.add_argument("--step", type=float, default=0.001, help="communication step in s (default 0.001)")
    ap.add_argument("--repeats", type=int, default=5, help="repetitions of each engine (default 5)")
    ap.add_argument("--reference-src", type=Path, metavar="DIR",
                    help="a clone or mirror of modelica/Reference-FMUs: also build and run "
                         + ", ".join(BUILT_REFERENCE))
    ap.add_argument("--only", help="comma-separated case names (or unique prefixes) to run")
    ap.add_argument("--json", nargs="?", const="-", metavar="PATH",
                    help="the figures as one JSON object, on stdout (the report then goes to "
                         "stderr) or into PATH")
    args = ap.parse_args(argv)
    if args.repeats < 1 or not args.duration > 0 or not args.step > 0:
        ap.error("--repeats must be >= 1, --duration and --step > 0")
    if abs(args.step * 1e9 - round(args.step * 1e9)) > 1e-6:
        ap.error(f"--step {args.step!r} is not a whole number of nanoseconds (libcosim's clock)")
    require_libcosim()
    data = emit_json(args, report, stdout_to_stderr)
    if not data["traces_agree"]:
        sys.exit(1)


def report(args: argparse.Namespace) -> dict:
    """Run every case with both engines, print the report; the figures for --json."""
    from icpwb.cosim.config.scenario import parse_scenario
    from icpwb.models_fmu.build import builtin

    load_before = loadavg()
    with tempfile.TemporaryDirectory(prefix="peer_libcosim_") as tmp:
        work = Path(tmp)
        ref = reference_fmus(args.reference_src, work)
        plant = {m: builtin(m, log=lambda s: print(s, file=sys.stderr)) for m in ("Motor", "Balloon", "Phantom")}
        todo = cases(ref, plant)
        if args.only:
            todo = select(todo, [w.strip() for w in args.only.split(",")])
        h = args.step
        block = max(1, round(BLOCK_S / h))
        setup = {}
        for c in todo:
            duration = min(args.duration, c.max_duration or args.duration)
            n = int(round(duration / h))
            setup[c.name] = (parse_scenario(scenario(c, duration, h), "peer_libcosim", work), n)
        icpwb_t = {c.name: Timing() for c in todo}
        lib_t = {c.name: Timing() for c in todo}
        last: dict[str, tuple[Run, Run]] = {}
        pools: set[int | None] = set()
        loops: dict[str, str] = {}
        for c in todo:  # warm-up, untimed: the compiled loop's first build, page cache, imports
            loaded, n = setup[c.name]
            run_icpwb(loaded, work / "warm.h5", n)
            run_libcosim(c, h, n, block)
        for r in range(args.repeats):
            for c in todo:
                loaded, n = setup[c.name]
                engines = [("icpwb", lambda: run_icpwb(loaded, work / f"r{r}.h5", n)),
                           ("libcosim", lambda: run_libcosim(c, h, n, block))]
                got = {}
                for name, run in (engines if r % 2 == 0 else engines[::-1]):
                    got[name] = run()
                a, loops[c.name] = got["icpwb"]
                b = got["libcosim"]
                pools.add(b.threads)
                for t, run in ((icpwb_t[c.name], a), (lib_t[c.name], b)):
                    t.block_us += run.block_us
                    t.run_us.append(run.run_s / n * 1e6)
                    t.first_ms.append(run.first_s * 1e3)
                last[c.name] = (a, b)
        # libcosim's step written out in fmpy, untimed: where the schemes differ, it shows
        # that libcosim's traces are that Jacobi step's
        jacobi = {c.name: jacobi_loop(c, h, setup[c.name][1], work) for c in todo if not c.jacobi}
    load_after = loadavg()

    versions = {p: metadata.version(p) for p in ("libcosimpy", "fmpy", "numpy", "h5py")}
    print(f"python {platform.python_version()}, " + ", ".join(f"{k} {v}" for k, v in versions.items())
          + f", cpus {os.cpu_count()}, {platform.machine()} {platform.system()} {platform.release()}")
    print(f"communication step {h:g} s, timed blocks of {block} steps, {args.repeats} interleaved "
          f"repetitions; load average {load_before} before, {load_after} after\n")
    names = max(len(c.name) for c in todo) + 1
    cols = [("steps", "", 6), ("icpwb us/step", "median / p99", 18), ("libcosim us/step", "median / p99", 18),
            ("icpwb/libcosim", "median / p99", 15), ("whole run us/step", "icpwb / libcosim", 18),
            ("first block ms", "icpwb / libcosim", 16)]
    print(f"{'case':<{names}}" + "".join(f"  {a:>{w}}" for a, _, w in cols))
    print(f"{'':<{names}}" + "".join(f"  {b:>{w}}" for _, b, w in cols))
    print("-" * (names + sum(w + 2 for *_, w in cols)))
    out_cases = []
    for c in todo:
        n = setup[c.name][1]
        a, b = icpwb_t[c.name].summary(), lib_t[c.name].summary()
        ratio = {k: a[k] / b[k] for k in a}
        cells = [(a["median_us_per_step"], a["p99_us_per_step"]), (b["median_us_per_step"], b["p99_us_per_step"]),
                 (ratio["median_us_per_step"], ratio["p99_us_per_step"]),
                 (a["run_median_us_per_step"], b["run_median_us_per_step"]),
                 (a["first_block_median_ms"], b["first_block_median_ms"])]
        print(f"{c.name:<{names}}  {n:>6}" + "".join(f"  {f'{x:.3g} / {y:.3g}':>{w}}"
                                                    for (x, y), (*_, w) in zip(cells, cols[1:])))
        out_cases.append({"name": c.name, "steps": n, "fmus": list(c.fmus), "connections": list(c.connections),
                          "icpwb_loop": loops[c.name], "icpwb": a, "libcosim": b,
                          "icpwb_over_libcosim": ratio,
                          "traces": compare(c, *last[c.name], jacobi.get(c.name))})
    print("\ntraces (last repetition, every sample of every channel): max |difference|, and the "
          "worst relative to the channel's largest |value|")

    def line(what: str, d: dict, checked: bool) -> str:
        verdict = ("round-off, met" if d["round_off"] else "NOT round-off") if checked else "not checked"
        chans = ", ".join(f"{ch} {v:.3g}" for ch, v in d["max_abs_diff"].items())
        return f"    {what}: worst {d['worst_rel_diff']:.2g} ({verdict})\n        {chans}"

    for c, o in zip(todo, out_cases):
        t = o["traces"]
        scheme = ("a Jacobi step in both engines" if t["same_scheme"] else
                  "Gauss-Seidel in icpwb, Jacobi in libcosim: the coupling scheme's difference")
        print(f"  {c.name} ({scheme})")
        print(line("icpwb - libcosim", t["icpwb_vs_libcosim"], t["same_scheme"]))
        if "jacobi_loop_vs_libcosim" in t:
            print(line("fmpy Jacobi loop - libcosim", t["jacobi_loop_vs_libcosim"], True))
    print(f"\nicpwb's stepping loop: {', '.join(sorted(set(loops.values())))}; threads libcosim's "
          f"execution started: {', '.join(map(str, sorted(pools, key=str)))}")
    failed = [o["name"] for o in out_cases if not o["traces"]["round_off_met"]]
    if failed:
        print(f"\nFAILED: the traces of {', '.join(failed)} differ by more than round-off")
    return {"python": platform.python_version(), "versions": versions, "cpus": os.cpu_count(),
            "load_average_before": load_before, "load_average_after": load_after,
            "communication_step_s": h, "block_steps": block, "repeats": args.repeats,
            "round_off_rel": ROUND_OFF, "libcosim_worker_threads": sorted(pools, key=str),
            "cases": out_cases, "traces_agree": not failed}


if __name__ == "__main__":
    main()
