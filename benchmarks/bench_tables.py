"""Regenerate Table II and Table III under the `bench` preset in docs/figures.md.

    python benchmarks/bench_tables.py [--out DIR] [--jobs 2] [--readme docs/figures.md]

Runs scenarios/bench/tracking_{pid,mpc,offset_free_mpc}.yaml and
scenarios/bench/modulation_{60,90}bpm.yaml through icpwb.cosim.run.batch (a complete run
is not run again) and writes the blocks `<!-- tables:bench_table2 -->` and
`<!-- tables:bench_table3 -->` with the same columns as benchmarks/paper_tables.py's
ideal tables.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from paper_tables import emit, table2, table3, variant  # noqa: E402

from icpwb.cosim.run.batch import RunItem, run_batch  # noqa: E402

TRACKING = [("PID (SIMC on the spring model)", "pid"),
            ("MPC, flat model about 0.63 mm (paper's structure)", "mpc"),
            ("offset-free MPC, input form, about 0.63 mm", "offset_free_mpc")]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="/tmp/icpwb-bench-tables", help="where the runs go")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--readme", type=Path, help="replace the tables' blocks in this file")
    args = ap.parse_args()
    t2 = [(label, kind, variant(f"bench/tracking_{kind}.yaml", f"bench-{kind}")) for label, kind in TRACKING]
    t3 = [(f"bench, {hr} BPM", variant(f"bench/modulation_{hr}bpm.yaml", f"bench-{hr}")) for hr in (60, 90)]
    items = [RunItem(i.name, i.scenario_file, i.raw, i.base_dir, args.out, i.source)
             for i in [i for _, _, i in t2] + [i for _, i in t3]]
    results = run_batch(items, jobs=args.jobs,
                        on_result=lambda r: print(f"  {r.name}: {r.status}", file=sys.stderr))
    failed = [r.name for r in results if r.status not in ("complete", "skipped")]
    if failed:
        print(f"{len(failed)} runs did not complete: {', '.join(failed)}", file=sys.stderr)
        return 1
    summaries = {r.name: r.summary for r in results}
    tables = {"bench_table2": table2(t2, summaries), "bench_table3": table3(t3, summaries)}
    emit(tables, args.readme)
    return 0


if __name__ == "__main__":
    sys.exit(main())
