"""The icpwb command line."""
from __future__ import annotations

import argparse
import sys
import traceback
from pathlib import Path

from fmpy import read_model_description

from models_fmu.build import CATALOG, DEFAULT_OUT, build_all
from models_fmu.frontend import ModelError
from models_fmu.inspect import check_fmu

from .baseline import beat_stats, parked_plant
from .plain import FMUError


def start_value(fmu: Path, name: str) -> float:
    """The start value of a variable as declared in an FMU's modelDescription.xml."""
    for v in read_model_description(str(fmu)).modelVariables:
        if v.name == name:
            return float(v.start)
    raise FMUError(f"{fmu.name}: no variable '{name}'")


def cmd_fmu_build(args) -> int:
    build_all(Path(args.out), models=args.model or None, force=args.force)
    return 0


def cmd_fmu_check(args) -> int:
    problems, table = check_fmu(Path(args.fmu))
    if problems:
        for p in problems:
            print(f"{args.fmu}: {p}", file=sys.stderr)
        return 1
    print(table)
    print(f"{args.fmu}: valid (fmpy found no problems)")
    return 0


def cmd_run(args) -> int:
    fmus = build_all(Path(args.fmu_dir), log=lambda m: print(m, file=sys.stderr))
    phantom = fmus[args.phantom]
    t_first = start_value(phantom, "t_first")
    print(f"Uncontrolled plant ({args.phantom}, motor parked at 0.63 mm), "
          f"{args.duration:g} s simulated per heart rate:")
    print(f"{'heart rate':>12}  {'mean ICP':>12}  {'peak-to-peak':>12}  beats")
    for hr in args.heart_rate:
        res = parked_plant(Path(args.fmu_dir), hr, duration=args.duration, phantom=args.phantom)
        s = beat_stats(res["time"], res["Phantom.icp"], hr, t_first)
        print(f"{hr:>8.0f} BPM  {s.mean_mmHg:>7.3f} mmHg  {s.amp_mmHg:>7.3f} mmHg  {s.beats}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="icpwb", description="ICP waveform workbench")
    p.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = p.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="build the FMUs and simulate the uncontrolled plant")
    run.add_argument("--fmu-dir", default=str(DEFAULT_OUT), help="where the FMUs are built")
    run.add_argument("--phantom", default="Phantom", choices=["Phantom", "PhantomStiff"])
    run.add_argument("--heart-rate", type=float, nargs="+", default=[60.0, 90.0])
    run.add_argument("--duration", type=float, default=12.0, help="simulated seconds")
    run.set_defaults(func=cmd_run)

    fmu = sub.add_parser("fmu", help="build or check FMUs").add_subparsers(dest="fmu_cmd", required=True)
    b = fmu.add_parser("build", help="compile the Modelica models into FMI 2.0 CS FMUs")
    b.add_argument("--out", default=str(DEFAULT_OUT), help="output folder (default ./fmus)")
    b.add_argument("--model", action="append", choices=[s.name for s in CATALOG],
                   help="build only this model (repeatable)")
    b.add_argument("--force", action="store_true", help="rebuild even if up to date")
    b.set_defaults(func=cmd_fmu_build)
    c = fmu.add_parser("check", help="validate an FMU with fmpy and print its interface")
    c.add_argument("fmu")
    c.set_defaults(func=cmd_fmu_check)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("icpwb: interrupted", file=sys.stderr)
        return 130
    except (ModelError, FMUError, OSError, ValueError) as exc:
        if args.debug:
            traceback.print_exc()
        print(f"icpwb: error: {exc}".splitlines()[0] if not isinstance(exc, ModelError)
              else f"icpwb: error: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:  # a last resort: still one line unless --debug
        if args.debug:
            traceback.print_exc()
        print(f"icpwb: error: {type(exc).__name__}: {exc}".splitlines()[0], file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
