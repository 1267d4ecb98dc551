"""Regenerate the tracking and learning tables of docs/figures.md: every run they quote, in one go.

    python benchmarks/paper_tables.py [--out DIR] [--jobs 2] [--seeds 5] [--only NAME,...]
                                      [--readme docs/figures.md]

Tables (each a block `<!-- tables:NAME -->` ... `<!-- /tables:NAME -->` in the page,
replaced with `--readme`):

* `table2`: Table II, the tracking experiment (30 s, seed 1) for the PID, the MPC with
  each identified model and the offset-free MPC with each disturbance form, over the
  whole run and after 5 s, beside the paper's figures;
* `costs`: each reading of the learning cost (icpwb.learning.cost) over `--seeds` seeds at 60
  and 90 BPM: amplification and mean rise (min / median / max), iterations, iterations
  that hit the settling cap, simulated learning time;
* `table3`: Table III at seed 1 (the scenarios as shipped) and the paper-literal run;
* `switches`: the lowest piston position after 5 s with the memory kept, cleared or
  reshaped at a change of theta, with and without the floor under the MPC's plan;
* `forms`: the two disturbance forms in the 90 BPM learning run, memory gain 0.5 and 1.

Runs go through icpwb.cosim.run.batch (supervised, `--jobs` at a time) into `--out`; a complete run
of the same scenario is not run again, so a second call only redraws the tables. The
full set is 55 runs (8 tracking runs, 47 learning runs of 8-30 s each): it took 22
minutes, two at a time, on a shared 2-core machine.
"""
from __future__ import annotations

import argparse
import copy
import re
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from icpwb.control.metrics import lowest_position, window_tracking
from icpwb.cosim.run.batch import RunItem, run_batch
from icpwb.cosim.results.recorder import open_run
from icpwb.cosim.config.scenario import SCENARIO_DIR, load_scenario
from icpwb.learning.report import switch_dips

OF_OUTPUT = {"controller.options.disturbance": "output",
             "controller.options.observer_poles": [0.4, 0.45, 0.5],
             "controller.options.memory_lag": 1}
NO_FLOOR = {"controller.options.undershoot_mm": None, "controller.options.brake_lead_s": 0.0}
PAPER_TABLE2 = {"pid": "32.3 / 0.316", "mpc": "8.0 / 0.119", "offset_free_mpc": "5.5 / 0.086"}
ENERGIES = ("sum", "mean", "mean_shift")
RATES = (60, 90)


# ------------------------------------------------------------------------------ runs
def variant(scenario: str, name: str, changes: dict | None = None) -> RunItem:
    """A run of a shipped scenario with `changes` (dotted keys, like a sweep's)."""
    loaded = load_scenario(SCENARIO_DIR / scenario)
    raw = copy.deepcopy(loaded.raw)
    raw["name"] = name
    for dotted, value in (changes or {}).items():
        *path, last = dotted.split(".")
        node = raw
        for key in path:
            node = node.setdefault(key, {})
        node[last] = value
    return RunItem(name, str(loaded.source), raw, str(loaded.base_dir), "", str(loaded.source))


def tracking_runs() -> list[tuple[str, str, RunItem]]:
    """(label, kind, run) of the Table II rows."""
    op, absolute = "motor_model_op.json", "motor_model.json"
    rows = [
        ("PID (SIMC on the spring model)", "pid", variant("tracking_pid.yaml", "t2-pid")),
        ("MPC, spring model anchored at 0 mm (motor_model.json)", "mpc",
         variant("tracking_mpc.yaml", "t2-mpc-absolute", {"controller.options.model": absolute})),
        ("MPC, spring model about 0.63 mm", "mpc",
         variant("tracking_mpc.yaml", "t2-mpc-op", {"controller.options.model": op})),
        ("**MPC, flat model about 0.63 mm (paper's structure)**", "mpc",
         variant("tracking_mpc.yaml", "t2-mpc-flat")),
        ("offset-free MPC, input form, spring model anchored at 0 mm (motor_model.json)", "offset_free_mpc",
         variant("tracking_offset_free_mpc.yaml", "t2-of-absolute",
                 {"controller.options.model": absolute})),
        ("**offset-free MPC, input form, about 0.63 mm (default)**", "offset_free_mpc",
         variant("tracking_offset_free_mpc.yaml", "t2-of-input")),
        ("offset-free MPC, output form (paper's B_d = 0, C_d = 1), about 0.63 mm",
         "offset_free_mpc", variant("tracking_offset_free_mpc.yaml", "t2-of-output", OF_OUTPUT)),
        ("offset-free MPC, input form, flat model", "offset_free_mpc",
         variant("tracking_offset_free_mpc.yaml", "t2-of-flat",
                 {"controller.options.model": "motor_model_op_flat.json"})),
    ]
    return rows


def cost_runs(seeds: int) -> dict[tuple[str, int, int], RunItem]:
    return {(energy, hr, seed): variant(f"modulation_{hr}bpm.yaml", f"cost-{energy}-{hr}-s{seed}",
                                        {"learning.energy": energy, "seed": seed})
            for energy in ENERGIES for hr in RATES for seed in range(1, seeds + 1)}


def switch_runs() -> dict[tuple[int, str, bool], RunItem]:
    out = {}
    for hr in RATES:
        for on_change in ("keep", "clear", "reshape"):
            for floor in (False, True):
                changes = {"controller.options.memory_on_change": on_change} | ({} if floor else NO_FLOOR)
                out[hr, on_change, floor] = variant(
                    f"modulation_{hr}bpm.yaml", f"switch-{hr}-{on_change}-{'floor' if floor else 'none'}",
                    changes)
    return out


def form_runs() -> dict[tuple[str, float], RunItem]:
    out = {}
    for form in ("input", "output"):
        for gain in (0.5, 1.0):
            changes = (OF_OUTPUT if form == "output" else {}) | {"controller.options.memory_gain": gain}
            out[form, gain] = variant("modulation_90bpm.yaml", f"form-{form}-g{gain}", changes)
    return out


# ---------------------------------------------------------------------------- tables
def _run_file(summary: dict) -> Path:
    return Path(summary["run_file"])


def _fmt(v, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def _spread(values: list[float], spec: str) -> str:
    return " / ".join(format(v, spec) for v in (min(values), statistics.median(values), max(values)))


def table2(rows, summaries) -> str:
    lines = ["| controller | NRMSE [%] | max. error [mm] | after 5 s: NRMSE [%] | after 5 s: max. error [mm] "
             "| position violations | paper NRMSE / MATE |", "|---|---:|---:|---:|---:|---:|---|"]
    for label, kind, item in rows:
        s = summaries[item.name]
        with open_run(_run_file(s)) as f:
            late = window_tracking(f, 5.0)
        tr = s["tracking"]
        cells = [f"{tr['nrmse_pct']:.2f}", f"{tr['mate_mm']:.3f}", f"{late['nrmse_pct']:.2f}",
                 f"{late['mate_mm']:.3f}"]
        if tr["mate_mm"] > 2.6:  # beyond the stroke: the loop is unstable
            cells = ["diverges"] * 4
        lines.append(f"| {label} | {' | '.join(cells)} | {s['constraint_violations']['position']} | "
                     f"{PAPER_TABLE2[kind]} |")
    return "\n".join(lines)


def costs(runs, summaries, seeds: int) -> str:
    lines = ["| cost reading | BPM | amplification (min / median / max) | max mean rise [%] | "
             "iterations | capped iterations | learning time [s], median | violations |",
             "|---|---:|---|---|---:|---:|---:|---:|"]
    for energy in ENERGIES:
        for hr in RATES:
            ss = [summaries[runs[energy, hr, seed].name] for seed in range(1, seeds + 1)]
            amp = [s["icp"]["amplification"] for s in ss]
            rise = [s["icp"]["max_mean_increase_pct"] for s in ss]
            its = [s["learning"]["iterations"] for s in ss]
            capped = sum(s["learning"]["unsettled_iterations"] for s in ss)
            time = statistics.median(s["learning"]["learning_time_s"] for s in ss)
            bad = sum(v or 0 for s in ss for v in s["constraint_violations"].values())
            lines.append(f"| `{energy}` | {hr} | {_spread(amp, '.3f')} | {_spread(rise, '.2f')} | "
                         f"{min(its)}-{max(its)} | {capped} of {sum(its)} | {time:.0f} | {bad} |")
    return "\n".join(lines)


def table3(cases, summaries) -> str:
    lines = ["| experiment | baseline p-p / mean [mmHg] | actuated p-p [mmHg] | amplification | "
             "AMP amplification | max mean increase (vs baseline / vs rest) | theta* (delay, magnitude) | "
             "capped iterations | lowest piston after 5 s | learning / whole run (simulated) | wall |",
             "|---|---|---|---|---|---|---|---:|---:|---|---:|"]
    for label, item in cases:
        s = summaries[item.name]
        icp, lb = s["icp"], s["learning"]
        with open_run(_run_file(s)) as f:
            low = lowest_position(f, 5.0)
        th = lb["theta_best"]
        guard = s["controller"].get("guard_trips")
        label += f" (guard trips: {guard})" if guard else ""
        lines.append(f"| {label} | {icp['baseline_p2p_mmHg']:.2f} / {icp['baseline_mean_mmHg']:.2f} | "
                     f"{icp['actuated_p2p_mmHg']:.2f} | **{icp['amplification']:.3f}** | "
                     f"{icp['amplification_amp']:.3f} | {icp['max_mean_increase_pct']:.2f} % / "
                     f"{icp['max_mean_increase_vs_rest_pct']:.2f} % | "
                     f"{th['delay_s']:.3f} s, {th['magnitude_mm']:.3f} mm | "
                     f"{lb['unsettled_iterations']} | {low:.3f} mm | {lb['learning_time_s']:.0f} s / "
                     f"{s['sim_time_s']:.0f} s | {s['wall_time_s']:.1f} s |")
    lines.append("| paper 60 / 90 BPM | 0.903 / 15.197, 0.991 / 14.668 | 1.704, 2.080 | 1.885, 2.099 | | "
                 "0.55 %, 1.28 % | 0.060 s, 1.066 mm; 0.069 s, 0.955 mm | | | under 2 min | |")
    return "\n".join(lines)


def switches(runs, summaries) -> str:
    lines = ["| memory at a change of theta | floor under the plan | lowest piston, first 2 beats "
             "after a change, 60 / 90 BPM [mm] | lowest piston, other beats [mm] | "
             "amplification 60 / 90 BPM |", "|---|---|---|---|---|"]
    for on_change in ("keep", "clear", "reshape"):
        for floor in (False, True):
            ss = [summaries[runs[hr, on_change, floor].name] for hr in RATES]
            dips = []
            for s in ss:
                with open_run(_run_file(s)) as f:
                    dips.append(switch_dips(f, 5.0))
            at = " / ".join(f"{d['at_switches_mm']:.3f}" for d in dips)
            other = " / ".join(f"{d['elsewhere_mm']:.3f}" for d in dips)
            amps = " / ".join(f"{s['icp']['amplification']:.3f}" for s in ss)
            floor_text = "trough, 6 ms lead" if floor else "none"
            lines.append(f"| `{on_change}` | {floor_text} | {at} | {other} | {amps} |")
    return "\n".join(lines)


def forms(runs, summaries) -> str:
    lines = ["| disturbance form | memory gain | max. error [mm] | lowest piston after 5 s [mm] | "
             "position violations | capped iterations | amplification |", "|---|---:|---:|---:|---:|---:|---:|"]
    for (form, gain), item in runs.items():
        s = summaries[item.name]
        with open_run(_run_file(s)) as f:
            low = lowest_position(f, 5.0)
        lines.append(f"| {form} | {gain:g} | {s['tracking']['mate_mm']:.3f} | {low:.3f} | "
                     f"{s['constraint_violations']['position']} | {s['learning']['unsettled_iterations']} | "
                     f"{s['icp']['amplification']:.3f} |")
    return "\n".join(lines)


# ------------------------------------------------------------------------------ main
def replace_blocks(readme: Path, tables: dict[str, str]) -> list[str]:
    text = readme.read_text()
    done = []
    for name, body in tables.items():
        pattern = re.compile(rf"(<!-- tables:{name} -->\n)(?:.*?\n)?(<!-- /tables:{name} -->)",
                             re.DOTALL)
        text, n = pattern.subn(lambda m, body=body: m.group(1) + body + "\n" + m.group(2), text)
        if n:
            done.append(name)
    readme.write_text(text)
    return done


def emit(tables: dict[str, str], readme: Path | None) -> None:
    """Print each table in its marker block; with `readme`, replace the blocks there too."""
    for name, body in tables.items():
        print(f"<!-- tables:{name} -->\n{body}\n")
    if readme:
        done = replace_blocks(readme, tables)
        print(f"replaced in {readme}: {', '.join(done) or 'nothing'}", file=sys.stderr)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="/tmp/icpwb-paper-tables", help="where the runs go")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--only", default="table2,costs,table3,switches,forms")
    ap.add_argument("--readme", type=Path, help="replace the tables' blocks in this file")
    args = ap.parse_args()
    only = set(args.only.split(","))

    t2 = tracking_runs() if "table2" in only else []
    cr = cost_runs(args.seeds if "costs" in only else 1) if only & {"costs", "table3"} else {}
    t3 = [("60 BPM", cr.get(("mean_shift", 60, 1))), ("90 BPM", cr.get(("mean_shift", 90, 1))),
          ("90 BPM, paper-literal", variant("modulation_90bpm_paper.yaml", "paper-90"))] \
        if "table3" in only else []
    sw = switch_runs() if "switches" in only else {}
    fr = form_runs() if "forms" in only else {}
    items = [i for _, _, i in t2] + list(cr.values()) + [i for _, i in t3] + list(sw.values()) + \
        list(fr.values())
    unique = list({i.name: RunItem(i.name, i.scenario_file, i.raw, i.base_dir, args.out, i.source)
                   for i in items}.values())

    def progress(res):
        print(f"  {res.name}: {res.status}" + (f" ({res.error})" if res.error else ""), file=sys.stderr)

    results = run_batch(unique, jobs=args.jobs, on_result=progress)
    failed = [r for r in results if r.status not in ("complete", "skipped")]
    if failed:
        print(f"{len(failed)} runs did not complete: {', '.join(r.name for r in failed)}", file=sys.stderr)
        return 1
    summaries = {r.name: r.summary for r in results}

    tables = {}
    if t2:
        tables["table2"] = table2(t2, summaries)
    if "costs" in only:
        tables["costs"] = costs(cr, summaries, args.seeds)
    if t3:
        tables["table3"] = table3(t3, summaries)
    if sw:
        tables["switches"] = switches(sw, summaries)
    if fr:
        tables["forms"] = forms(fr, summaries)
    emit(tables, args.readme)
    return 0


if __name__ == "__main__":
    sys.exit(main())
