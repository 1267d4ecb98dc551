"""Check that two run files hold bit-identical traces (a refactor, a renamed plant, a rerun).

    python scripts/same_traces.py RUN_A.h5 RUN_B.h5 [--rename Motor=Drive ...] [--groups traces controller]

Every dataset under the groups of run A must exist in run B (under its renamed channel
name: `--rename Motor=Drive` maps instance Motor of A to Drive of B) with the same shape
and the same bytes; NaNs compare equal. Prints one line per group and exits 1 on the
first group that differs.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _runfile import open_run  # noqa: E402


def renamed(name: str, mapping: dict[str, str]) -> str:
    """`name` with each '<instance>.' prefix (also after 'measured.' / 'command.') renamed."""
    parts = name.split(".")
    return ".".join(mapping.get(p, p) if i < len(parts) - 1 else p for i, p in enumerate(parts))


def compare(a, b, group: str, mapping: dict[str, str], ignore=()) -> list[str]:
    """Differences of /group between open files a and b (empty: identical)."""
    problems = []
    for name in a[group]:
        if name in ignore:
            continue
        other = renamed(name, mapping)
        if other not in b[group]:
            problems.append(f"/{group}/{other} missing in B")
            continue
        x, y = a[group][name][:], b[group][other][:]
        if x.shape != y.shape:
            problems.append(f"/{group}/{name}: shape {x.shape} vs {y.shape}")
        elif not np.array_equal(x, y, equal_nan=True):
            k = int(np.flatnonzero(~((x == y) | (np.isnan(x) & np.isnan(y))))[0])
            problems.append(f"/{group}/{name}: first difference at row {k}: {x[k]!r} vs {y[k]!r}")
    return problems


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    p.add_argument("--rename", nargs="*", default=[], metavar="A=B",
                   help="instance names of run A and what they are called in run B")
    p.add_argument("--groups", nargs="*", default=["traces", "controller"])
    p.add_argument("--ignore", nargs="*", default=["time_us"],
                   help="datasets not compared (default: the wall-clock tick timing)")
    args = p.parse_args(argv)
    mapping = dict(pair.split("=", 1) for pair in args.rename)
    try:
        with open_run(args.a) as a, open_run(args.b) as b:
            for group in args.groups:
                if group not in a or group not in b:
                    print(f"/{group}: missing in {'A' if group not in a else 'B'}")
                    return 1
                problems = compare(a, b, group, mapping, args.ignore)
                if problems:
                    print(f"/{group}: {len(problems)} difference(s); {problems[0]}")
                    return 1
                n = len([k for k in a[group] if k not in args.ignore])
                print(f"/{group}: {n} datasets bit-identical")
    except (OSError, ValueError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
