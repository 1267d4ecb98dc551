"""Overhead of the workbench master: wall time per simulated second of the plant-only scenario.

The plant of scenarios/plant_only.yaml (Balloon then Phantom, Gauss-Seidel, 1 ms communication
step, Phantom.icp -> Balloon.icp, Balloon.volume -> Phantom.balloon_volume, Balloon.position =
0.63, heart_rate 60) is run, in one process and R interleaved repetitions, by:

1. the workbench master: icpwb.cosim.run.runner.run_scenario end to end (FMU loading, HDF5 run file,
   summary), and Master.run alone (the stepping loop with its HDF5 traces), once with the
   compiled stepping loop (icpwb.cosim.step.ckernel) and once with the Python loop;
2. fmpy.simulate_fmu on each FMU alone with constant inputs (no coupling: a reference for
   the cost of fmpy's own loop), the two times summed;
3. a bare loop: the two FMU2Slave instances coupled by hand (setReal/doStep/getReal per step,
   value references resolved once, only the ICP kept in a preallocated array).

4. the C floor: each FMU's own fmi2DoStep called from C (benchmarks/c/step_floor.c, with
   the constant inputs of 2.), the two mean step times summed.

It prints medians and minima, microseconds per communication step, the ratios (targets:
compiled Master.run <= 2.0x the C floor and <= 0.25x the bare loop), the part of the
compiled Master.run spent appending trace blocks to HDF5, checks that the two masters'
traces are bit-identical and agree with the bare loop's ICP, and profiles one Master.run.
`--json` prints one JSON object on stdout (the report goes to stderr), `--json PATH`
writes it to PATH: the medians of this one run in us per step (master_us_per_step is the
compiled Master.run) and the three acceptance ratios, master_over_c_floor (<= 2.0),
master_over_bare_fmpy (<= 0.25) and me_cvode_over_simulate_fmu (<= 1.0), each with its
target and whether it was met.

A second part compares FMI versions and interfaces on one model: the test suite's
hand-written SI phantom (tests/c_fmus.py, one RK4 sub-step per 1 ms step) built as FMI 2.0
Co-Simulation, FMI 3.0 Co-Simulation and FMI 2.0 Model Exchange, each run alone with
constant inputs by Master.run (Real outputs only, and every output with the Integer and
Boolean ones), and the Model Exchange one also by fmpy.simulate_fmu (both with CVode,
rtol 1e-6, outputs every 1 ms).

    python benchmarks/master_overhead.py [--duration S] [--repeats R] [--fmu-dir DIR] [--no-versions]
                                         [--json [PATH]]
"""
from __future__ import annotations

import argparse
import contextlib
import cProfile
import json
import os
import platform
import pstats
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import fmpy
import h5py
import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.model_description import ModelDescription

from icpwb.cosim.step import ckernel
from icpwb.cosim.results import recorder as recorder_mod
from icpwb.cosim.step.master import Master
from icpwb.cosim.results.recorder import Recorder
from icpwb.cosim.run.runner import run_scenario
from icpwb.cosim.config.scenario import Loaded, load_scenario, parse_scenario
from icpwb.models_fmu.build import build_all

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "plant_only.yaml"
FLOOR_SOURCE = Path(__file__).resolve().parent / "c" / "step_floor.c"
POSITION, HEART_RATE = 0.63, 60.0
COMPILED = "Master.run compiled (stepping + traces)"
PYTHON = "Master.run python (stepping + traces)"
FLOOR = "C floor: doStep from C (both FMUs summed)"
STEPPING = "Master.run compiled less HDF5 appends"
# Constant inputs/parameters of each FMU when simulate_fmu runs it alone.
ALONE: dict[str, dict[str, float]] = {
    "Balloon": {"position": POSITION, "icp": 15.0},
    "Phantom": {"balloon_volume": 0.0, "heart_rate": HEART_RATE},
}


@dataclass(frozen=True)
class Unzipped:
    """One FMU, extracted once, with its model description."""

    name: str
    md: ModelDescription
    unzipped: str

    @classmethod
    def of(cls, name: str, fmu: Path, work: Path) -> "Unzipped":
        return cls(name, read_model_description(str(fmu)), extract(str(fmu), unzipdir=str(work / name)))

    def vr(self, var: str) -> int:
        return next(v.valueReference for v in self.md.modelVariables if v.name == var)

    def slave(self) -> FMU2Slave:
        s = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzipped,
                      modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=self.name)
        s.instantiate()
        return s


# ---------------------------------------------------------------- the measured methods
# Each returns the wall time in seconds of one run of `duration` simulated seconds.

def time_run_scenario(loaded: Loaded, out: Path) -> float:
    """icpwb.cosim.run.runner.run_scenario end to end, as its summary reports it (wall per sim time)."""
    summary = run_scenario(loaded, out)
    return summary["wall_time_s"] / summary["sim_time_s"] * loaded.scenario.duration


def time_master_loop(loaded: Loaded, run_file: Path, profiler: cProfile.Profile | None = None,
                     loop: str = "auto", writes: list[float] | None = None) -> float:
    """Master.run alone (initialisation, stepping, HDF5 traces); FMU loading is outside.
    `loop`: the master's stepping loop; `writes` gets the seconds spent appending trace
    blocks to the file."""
    master = Master(loaded, None, loop=loop)
    recorder = Recorder(run_file, {})
    stream_write = recorder_mod.Stream.write
    spent = [0.0]

    def timed_write(stream) -> None:
        t = time.perf_counter()
        stream_write(stream)
        spent[0] += time.perf_counter() - t

    recorder_mod.Stream.write = timed_write
    try:
        t0 = time.perf_counter()
        if profiler is not None:
            profiler.runcall(master.run, recorder)
        else:
            counters = master.run(recorder)
            if loop != "auto" and counters["master_loop"] != loop:
                raise RuntimeError(f"Master.run used the {counters['master_loop']} loop, not {loop}")
        wall = time.perf_counter() - t0
        if writes is not None:
            writes.append(spent[0])
        return wall
    finally:
        recorder_mod.Stream.write = stream_write
        recorder.close("complete")
        master.close()


def build_floor(work: Path) -> Path:
    """benchmarks/c/step_floor.c compiled against fmpy's FMI 2.0 headers."""
    exe = work / "step_floor"
    headers = Path(fmpy.__file__).parent / "c-code"
    subprocess.run([shutil.which("gcc") or "gcc", "-O2", "-I", str(headers), str(FLOOR_SOURCE),
                    "-o", str(exe), "-ldl", "-lm"], check=True)
    return exe


def time_floor(exe: Path, fmu: "Unzipped", n_steps: int, h: float) -> float:
    """Seconds of n_steps bare fmi2DoStep calls of one FMU from C (the mean step x n)."""
    so = Path(fmu.unzipped) / "binaries" / "linux64" / f"{fmu.md.coSimulation.modelIdentifier}.so"
    args = [str(exe), str(so), fmu.md.guid, (Path(fmu.unzipped) / "resources").as_uri(), str(n_steps), repr(h)]
    args += [f"{fmu.vr(k)}={v!r}" for k, v in ALONE[fmu.name].items()]
    out = json.loads(subprocess.run(args, check=True, capture_output=True, text=True).stdout)
    return out["mean_us"] * 1e-6 * n_steps


def time_simulate_fmu(fmu: Unzipped, duration: float, h: float) -> float:
    """fmpy.simulate_fmu on one FMU alone with constant inputs (extraction done beforehand)."""
    t0 = time.perf_counter()
    fmpy.simulate_fmu(fmu.unzipped, model_description=fmu.md, fmi_type="CoSimulation",
                      stop_time=duration, step_size=h, output_interval=h, start_values=ALONE[fmu.name])
    return time.perf_counter() - t0


def time_bare_loop(balloon: Unzipped, phantom: Unzipped, duration: float, h: float,
                   icp: np.ndarray) -> float:
    """Balloon and Phantom coupled by hand with FMU2Slave; fills icp[0..n] with Phantom.icp."""
    b, p = balloon.slave(), phantom.slave()
    b_pos, b_icp, b_vol = ([balloon.vr(n)] for n in ("position", "icp", "volume"))
    p_vol, p_icp, p_hr = ([phantom.vr(n)] for n in ("balloon_volume", "icp", "heart_rate"))
    n = len(icp) - 1
    t0 = time.perf_counter()
    p.setReal(p_hr, [HEART_RATE])
    for s in (b, p):
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
    b.setReal(b_pos + b_icp, [POSITION, 0.0])  # Phantom.icp is not known yet (as in the master)
    p.setReal(p_vol, b.getReal(b_vol))
    for s in (b, p):
        s.exitInitializationMode()
    y = p.getReal(p_icp)
    icp[0] = y[0]
    for k in range(n):
        t = k * h
        b.setReal(b_icp, y)
        b.doStep(t, h)
        p.setReal(p_vol, b.getReal(b_vol))
        p.doStep(t, h)
        y = p.getReal(p_icp)
        icp[k + 1] = y[0]
    wall = time.perf_counter() - t0
    for s in (b, p):
        s.terminate()
        s.freeInstance()
    return wall


# ---------------------------------------------------------------- reporting
def top_functions(profiler: cProfile.Profile, n: int) -> list[str]:
    """The n functions with the largest own time, one formatted line each."""
    rows = sorted(pstats.Stats(profiler).stats.items(), key=lambda kv: kv[1][2], reverse=True)[:n]
    out = []
    for (file, line, func), (_, calls, tottime, cumtime, _) in rows:
        where = func if file == "~" else f"{Path(file).parent.name}/{Path(file).name}:{line}({func})"
        out.append(f"  {tottime:8.3f} {cumtime:8.3f} {calls:>9}  {where}")
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=20.0,
                    help="simulated seconds per run (default 20)")
    ap.add_argument("--repeats", type=int, default=5, help="repetitions of each method (default 5)")
    ap.add_argument("--fmu-dir", type=Path, help="build/reuse the FMUs here (default: a temp dir)")
    ap.add_argument("--json", nargs="?", const="-", metavar="PATH",
                    help="the medians (us per step) and ratios of this run as one JSON object, on "
                         "stdout (the report then goes to stderr) or into PATH")
    ap.add_argument("--no-versions", action="store_true",
                    help="skip the FMI 2 / FMI 3 / Model Exchange comparison")
    args = ap.parse_args(argv)
    if args.repeats < 1 or not args.duration > 0:
        ap.error("--repeats must be >= 1 and --duration > 0")
    emit_json(args, report)


def emit_json(args: argparse.Namespace, report: Callable[[argparse.Namespace], dict],
              quiet: Callable = lambda: contextlib.redirect_stdout(sys.stderr)) -> dict:
    """report(args), printed as it goes; with `--json -` its prints go to stderr (`quiet`)
    and the JSON alone to stdout, with `--json PATH` the JSON to PATH. Returns the data."""
    if args.json == "-":
        with quiet():
            data = report(args)
        print(json.dumps(data, indent=2))
        return data
    data = report(args)
    if args.json:
        Path(args.json).write_text(json.dumps(data, indent=2) + "\n")
        print(f"wrote {args.json}")
    return data


def report(args: argparse.Namespace) -> dict:
    """Run every method, print the report; the medians and ratios for --json."""
    with tempfile.TemporaryDirectory(prefix="master_overhead_") as tmp:
        work = Path(tmp)
        fmu_dir = (args.fmu_dir or work / "fmus").resolve()
        fmus = build_all(fmu_dir, models=list(ALONE), log=lambda m: print(m, file=sys.stderr))
        os.environ["ICPWB_FMU_DIR"] = str(fmu_dir)  # the scenario's builtin: paths resolve here
        base = load_scenario(SCENARIO)
        loaded = parse_scenario(dict(base.raw, duration=args.duration), "bench", base.base_dir)
        sc = loaded.scenario
        h = sc.plant.communication_step
        n_steps = int(round(sc.duration / h))
        assert list(sc.plant.fmus) == list(ALONE), "plant_only.yaml no longer steps Balloon, Phantom"
        balloon, phantom = (Unzipped.of(n, fmus[n], work) for n in ALONE)
        run_file, icp_bare = work / "master.h5", np.empty(n_steps + 1)
        floor_exe = build_floor(work)
        writes: list[float] = []
        nop_us = ckernel.nop_call_us()

        methods: dict[str, Callable[[], float]] = {
            "run_scenario (load + HDF5 + summary)": lambda: time_run_scenario(loaded, work / "runs"),
            COMPILED: lambda: time_master_loop(loaded, run_file, loop="compiled", writes=writes),
            PYTHON: lambda: time_master_loop(loaded, work / "python.h5", loop="python"),
            "simulate_fmu Balloon alone": lambda: time_simulate_fmu(balloon, sc.duration, h),
            "simulate_fmu Phantom alone": lambda: time_simulate_fmu(phantom, sc.duration, h),
            "bare FMU2Slave loop (coupled)": lambda: time_bare_loop(balloon, phantom, sc.duration, h,
                                                                    icp_bare),
            "C floor Balloon doStep": lambda: time_floor(floor_exe, balloon, n_steps, h),
            "C floor Phantom doStep": lambda: time_floor(floor_exe, phantom, n_steps, h),
        }
        walls: dict[str, list[float]] = {name: [] for name in methods}
        for _ in range(args.repeats):  # interleaved, so that drift hits every method alike
            for name, run in methods.items():
                walls[name].append(run())
        fmpy_sum = "fmpy.simulate_fmu (each FMU alone, summed)"
        walls[fmpy_sum] = [a + b for a, b in zip(walls["simulate_fmu Balloon alone"],
                                                 walls["simulate_fmu Phantom alone"])]
        walls[FLOOR] = [a + b for a, b in zip(walls.pop("C floor Balloon doStep"),
                                              walls.pop("C floor Phantom doStep"))]
        walls[STEPPING] = [w - x for w, x in zip(walls[COMPILED], writes)]

        with h5py.File(run_file, "r") as f, h5py.File(work / "python.h5", "r") as g:
            icp_master = f["traces/Phantom.icp"][:]
            identical = sorted(f["traces"]) == sorted(g["traces"]) and all(
                np.array_equal(f["traces"][n][:], g["traces"][n][:]) for n in f["traces"])
        profiler = cProfile.Profile()
        time_master_loop(loaded, work / "profiled.h5", profiler, loop="compiled")

    print(f"python {platform.python_version()} ({platform.python_implementation()}), "
          f"fmpy {fmpy.__version__}, numpy {np.__version__}, h5py {h5py.__version__}, "
          f"cpus {os.cpu_count()}, {platform.machine()} {platform.system()} {platform.release()}")
    print(f"scenario {SCENARIO.name}: {sc.duration:g} s simulated = {n_steps} steps of {h:g} s, "
          f"FMUs {' -> '.join(sc.plant.fmus)}; {args.repeats} interleaved repetitions\n")
    head = f"{'method':<46}{'wall s per sim s':>20}{'us per step':>18}"
    print(head)
    print(f"{'':<46}{'median / min':>20}{'median / min':>18}")
    print("-" * len(head))
    med = {name: statistics.median(w) for name, w in walls.items()}
    for name, w in walls.items():
        per_s = f"{med[name] / sc.duration:.4f} / {min(w) / sc.duration:.4f}"
        per_step = f"{med[name] / n_steps * 1e6:.2f} / {min(w) / n_steps * 1e6:.2f}"
        print(f"{name:<46}{per_s:>20}{per_step:>18}")
    print("\nnote: simulate_fmu runs each FMU alone with constant inputs (no coupling, no exchange\n"
          "      between FMUs): a reference for fmpy's own loop cost, not the same co-simulation.")

    bare, loop, floor = med["bare FMU2Slave loop (coupled)"], med[COMPILED], med[FLOOR]
    full, python = med["run_scenario (load + HDF5 + summary)"], med[PYTHON]
    print("\nratios of medians:")
    print(f"  Master.run compiled / C floor      {loop / floor:6.2f}x  (target <= 2.0x: "
          f"{'met' if loop / floor <= 2.0 else 'NOT met'})")
    print(f"  Master.run compiled / bare loop    {loop / bare:6.2f}x  (target <= 0.25x: "
          f"{'met' if loop / bare <= 0.25 else 'NOT met'})")
    print(f"  stepping only       / C floor      {med[STEPPING] / floor:6.2f}x  (compiled Master.run "
          f"less its HDF5 trace appends)")
    print(f"  Master.run python   / bare loop    {python / bare:6.2f}x")
    print(f"  Master.run python   / compiled     {python / loop:6.2f}x")
    print(f"  run_scenario        / bare loop    {full / bare:6.2f}x")
    print(f"  Master.run compiled / simulate_fmu {loop / med[fmpy_sum]:6.2f}x")
    print(f"  run_scenario        / simulate_fmu {full / med[fmpy_sum]:6.2f}x")
    write_us = statistics.median(writes) / n_steps * 1e6
    print(f"\nHDF5 trace block appends in the compiled Master.run: {write_us:.2f} us per step (median); "
          f"one ctypes call into the kernel: {nop_us:.2f} us")
    print(f"two masters' /traces bit-identical: {'yes' if identical else 'NO'}")
    same = icp_master.shape == icp_bare.shape
    diff = float(np.max(np.abs(icp_master - icp_bare))) if same else float("inf")
    print(f"\nICP check (/traces/Phantom.icp of the master vs the bare loop, {icp_bare.size} samples): "
          f"max |diff| = {diff:.3g} mmHg -> {'agree (< 1e-12)' if diff < 1e-12 else 'DIFFER'}")

    print(f"\ncProfile of one Master.run ({sc.duration:g} s simulated), top 8 by tottime\n"
          "(the ctypes calls into the FMU count in their caller's tottime):")
    print(f"  {'tottime':>8} {'cumtime':>8} {'calls':>9}  function")
    print("\n".join(top_functions(profiler, 8)))
    us = {k: v / n_steps * 1e6 for k, v in med.items()}
    data = {"master_us_per_step": us[COMPILED], "python_master_us_per_step": us[PYTHON],
            "bare_fmpy_us_per_step": us["bare FMU2Slave loop (coupled)"],
            "c_floor_us_per_step": us[FLOOR], "stepping_us_per_step": us[STEPPING],
            "hdf5_trace_writes_us_per_step": write_us,
            "run_scenario_us_per_step": us["run_scenario (load + HDF5 + summary)"],
            "simulate_fmu_us_per_step": us[fmpy_sum], "ctypes_call_us": nop_us,
            "master_over_c_floor": loop / floor, "master_over_c_floor_target": 2.0,
            "master_over_c_floor_met": loop / floor <= 2.0,
            "master_over_bare_fmpy": loop / bare, "master_over_bare_fmpy_target": 0.25,
            "master_over_bare_fmpy_met": loop / bare <= 0.25,
            "traces_bit_identical": identical, "duration_s": sc.duration, "steps": n_steps,
            "repeats": args.repeats, "statistic": "median over repeats", "cpus": os.cpu_count()}
    if not args.no_versions:
        data.update(versions(args.duration, args.repeats))
    return data


# ---------------------------------------------------------------- FMI 2 / FMI 3 / ME
VERSIONS_YAML = """\
name: {name}
duration: {duration}
plant:
  communication_step: 0.001
  fmus:
    Brain: {{path: {path}, parameters: {{cs_step: 0.001}}{extra}}}
  inputs: {{Brain.heart_rate: 1.0, Brain.v_balloon: 1.0e-7}}
{record}"""


def versions(duration: float, repeats: int) -> dict:
    """Master.run per step on one model as FMI 2.0 CS, FMI 3.0 CS, FMI 2.0 ME; the ME one
    against fmpy.simulate_fmu (both CVode). Returns the JSON part."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    import c_fmus

    with tempfile.TemporaryDirectory(prefix="fmi_versions_") as tmp:
        work = Path(tmp)
        fmu2 = c_fmus.build(c_fmus.SI_PHANTOM, work, 2, ("cs", "me"))
        fmu3 = c_fmus.build(c_fmus.SI_PHANTOM, work, 3, ("cs",))
        real_only = "  record: [Brain.p_icp, Brain.ecg_V]\n"
        cases = {
            "FMI 2.0 CS, Real outputs": (fmu2, "", real_only),
            "FMI 3.0 CS, Real outputs": (fmu3, "", real_only),
            "FMI 2.0 CS, all outputs": (fmu2, "", ""),
            "FMI 3.0 CS, all outputs": (fmu3, "", ""),
            "FMI 2.0 ME (CVode), all outputs": (fmu2, ", interface: me", ""),
        }
        loaded = {name: parse_scenario(yaml_load(VERSIONS_YAML.format(
            name=f"v{i}", duration=duration, path=path, extra=extra, record=rec)), "versions", work)
            for i, (name, (path, extra, rec)) in enumerate(cases.items())}
        walls: dict[str, list[float]] = {name: [] for name in cases}
        walls["fmpy.simulate_fmu ME (CVode)"] = []
        md = read_model_description(str(fmu2))
        unz = extract(str(fmu2), unzipdir=str(work / "me_unzipped"))
        for r in range(repeats):
            for name, ld in loaded.items():
                walls[name].append(time_master_loop(ld, work / f"v{r}.h5"))
            t0 = time.perf_counter()
            fmpy.simulate_fmu(unz, model_description=md, fmi_type="ModelExchange", stop_time=duration,
                              output_interval=0.001, relative_tolerance=1e-6,
                              start_values={"heart_rate": 1.0, "v_balloon": 1e-7, "cs_step": 0.001})
            walls["fmpy.simulate_fmu ME (CVode)"].append(time.perf_counter() - t0)
    n = int(round(duration / 0.001))
    med = {k: statistics.median(v) for k, v in walls.items()}
    print(f"\nFMI versions and interfaces: SI phantom alone, {duration:g} s = {n} steps of 1 ms, "
          f"{repeats} repetitions")
    print(f"{'method':<44}{'us per step':>18}")
    print(f"{'':<44}{'median / min':>18}")
    for k, v in walls.items():
        print(f"{k:<44}{med[k] / n * 1e6:>9.2f} / {min(v) / n * 1e6:.2f}")
    print("\nratios of medians:")
    for what in ("Real outputs", "all outputs"):
        r = med[f"FMI 3.0 CS, {what}"] / med[f"FMI 2.0 CS, {what}"]
        print(f"  FMI 3.0 / FMI 2.0 CS ({what}) {r:6.2f}x  (target <= 1.1x: {'met' if r <= 1.1 else 'NOT met'})")
    r = med["FMI 2.0 ME (CVode), all outputs"] / med["fmpy.simulate_fmu ME (CVode)"]
    print(f"  Master.run ME / simulate_fmu ME      {r:6.2f}x  (target <= 1.0x: {'met' if r <= 1.0 else 'NOT met'})")
    r3 = {w: med[f"FMI 3.0 CS, {w}"] / med[f"FMI 2.0 CS, {w}"] for w in ("Real outputs", "all outputs")}
    return {"me_cvode_master_us_per_step": med["FMI 2.0 ME (CVode), all outputs"] / n * 1e6,
            "me_cvode_simulate_fmu_us_per_step": med["fmpy.simulate_fmu ME (CVode)"] / n * 1e6,
            "me_cvode_over_simulate_fmu": r, "me_cvode_over_simulate_fmu_target": 1.0,
            "me_cvode_over_simulate_fmu_met": r <= 1.0,
            "fmi3_over_fmi2_cs_real_outputs": r3["Real outputs"], "fmi3_over_fmi2_cs_all_outputs": r3["all outputs"]}


def yaml_load(text: str) -> dict:
    import yaml

    return yaml.safe_load(text)


if __name__ == "__main__":
    main()
