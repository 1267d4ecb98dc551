"""Wall time of the 90 BPM modulation experiment, split into its parts.

    python benchmarks/learning_run.py [--scenario scenarios/modulation_90bpm.yaml] [--repeats 3]

First the whole experiment is timed as a user runs it (median of the repeats, with the
real-time factor, the process's CPU time, and the unprofiled time of the GP and of all
HDF5 appends; on a shared machine the CPU figure is the one to compare). Then one
more run under cProfile attributes the time to FMU stepping (the compiled stepping loop,
or doStep and the get/set calls into the FMUs), the controller (trigger, reference,
observer, QP), the GP (fit and acquisition), the learning results written as they arise
(icpwb.learning.io) and logging (HDF5 blocks of the traces). The profiler slows Python code more than C code, so the split is reported as
shares of the profiled run, next to the unprofiled wall time.
"""
from __future__ import annotations

import argparse
import cProfile
import os
import platform
import pstats
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PARTS = {  # part -> (file suffix, function name) pairs whose cumulative time it owns
    "FMU stepping": [("cosim/fmi/fmu.py", "do_step"), ("cosim/fmi/fmu.py", "get"), ("cosim/fmi/fmu.py", "set"),
                     ("cosim/step/ckernel.py", "run")],
    "controller (tracking)": [("control/tracking.py", "step")],  # minus the next two, see below
    "GP fit + acquisition": [("learning/bo.py", "tell"), ("learning/bo.py", "ask"),
                             ("learning/bo.py", "posterior")],
    "learning results (HDF5)": [("learning/io.py", f) for f in ("iteration", "period", "posterior",
                                                                 "info")],
    "logging (HDF5)": [("cosim/results/recorder.py", "write"), ("cosim/results/recorder.py", "close")],
}


class AppendClock:
    """Wall time spent in icpwb.cosim.results.recorder._append (every HDF5 append: traces, controller
    log, learning tables), measured without the profiler."""

    def __init__(self) -> None:
        import icpwb.cosim.results.recorder as recorder

        self.seconds, self.module, self.inner = 0.0, recorder, recorder._append
        recorder._append = self._timed

    def _timed(self, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return self.inner(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - t0

    def close(self) -> None:
        self.module._append = self.inner


def run_once(scenario: Path, out: Path):
    from icpwb.cosim.run.runner import run_scenario
    from icpwb.cosim.config.scenario import load_scenario

    return run_scenario(load_scenario(scenario), out)


def split(stats: pstats.Stats) -> dict[str, float]:
    shares = {}
    for part, keys in PARTS.items():
        total = 0.0
        for (file, _, name), (_, _, _, cum, _) in stats.stats.items():
            if any(file.endswith(f) and name == fn for f, fn in keys):
                total += cum
        shares[part] = total
    return shares


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "modulation_90bpm.yaml"))
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="learning_bench_") as tmp:
        os.environ.setdefault("ICPWB_FMU_DIR", str(Path(tmp) / "fmus"))
        from icpwb.models_fmu.build import build_all

        build_all(Path(os.environ["ICPWB_FMU_DIR"]), log=lambda m: None)
        print(f"python {platform.python_version()}, cpus {os.cpu_count()}, scenario {Path(args.scenario).name}")
        walls, cpus, appends, gps, summary = [], [], [], [], None
        for r in range(args.repeats):
            clock = AppendClock()
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                summary = run_once(Path(args.scenario), Path(tmp) / f"r{r}")
            finally:
                clock.close()
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
            appends.append(clock.seconds)
            gps.append(summary["controller"]["gp_time_s"])
        sim = summary["sim_time_s"]
        wall = statistics.median(walls)
        print(f"simulated {sim:.1f} s in {wall:.2f} s wall (median of {args.repeats}; min {min(walls):.2f} s)"
              f" -> {sim / wall:.1f}x real time (target >= 80x)")
        # CPU seconds of this process: what a machine shared with other jobs still measures
        # (wall time there includes the waits for a core).
        cpu = statistics.median(cpus)
        print(f"  CPU {cpu:.2f} s (median; min {min(cpus):.2f} s) -> {sim / cpu:.1f}x real time per CPU second;"
              f" load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cpus")
        print(f"  iterations {summary['learning']['iterations']}, amplification "
              f"{summary['icp'].get('amplification', float('nan')):.3f}, controller tick p50 "
              f"{summary['controller_timing_us']['p50']:.1f} us, p99 {summary['controller_timing_us']['p99']:.1f} us")
        # The cost of compressing the streams (output.compress: shuffle + deflate), same runs.
        from icpwb.cosim.config.scenario import load_scenario, parse_scenario
        from icpwb.cosim.results.recorder import DEFLATE_LEVEL
        from icpwb.cosim.run.runner import run_scenario

        base = load_scenario(Path(args.scenario))
        packed = parse_scenario(dict(base.raw, output=dict(base.raw.get("output") or {}, compress=True)),
                                base.source, base.base_dir)
        deflated = []
        for r in range(args.repeats):
            t0 = time.perf_counter()
            s = run_scenario(packed, Path(tmp) / f"deflate{r}")
            deflated.append(time.perf_counter() - t0)
        size_plain = Path(summary["run_file"]).stat().st_size
        size_deflate = Path(s["run_file"]).stat().st_size
        print(f"  output.compress (shuffle + deflate level {DEFLATE_LEVEL}): {size_deflate / 1e6:.1f} MB vs "
              f"{size_plain / 1e6:.1f} MB ({size_deflate / size_plain:.2f}x); wall {statistics.median(deflated):.2f} s "
              f"vs {wall:.2f} s (ratio {statistics.median(deflated) / wall:.3f})")
        prof = cProfile.Profile()
        t0 = time.perf_counter()
        prof.enable()
        run_once(Path(args.scenario), Path(tmp) / "profiled")
        prof.disable()
        profiled = time.perf_counter() - t0
        shares = split(pstats.Stats(prof))
        # The GP and the learning results run inside the controller's tick (at a beat
        # boundary): count them once.
        shares["controller (tracking)"] -= shares["GP fit + acquisition"] + shares["learning results (HDF5)"]
        print(f"  unprofiled medians: GP fit + acquisition {statistics.median(gps):.3f} s, HDF5 appends "
              f"{statistics.median(appends):.3f} s of the {wall:.2f} s")
        print(f"\nprofiled run: {profiled:.2f} s wall (profiler overhead included)")
        print(f"{'part':<26}{'s (profiled)':>14}{'share':>9}")
        for part, s in shares.items():
            print(f"{part:<26}{s:>14.2f}{100 * s / profiled:>8.1f}%")
        rest = profiled - sum(shares.values())
        print(f"{'master loop, rest':<26}{rest:>14.2f}{100 * rest / profiled:>8.1f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
