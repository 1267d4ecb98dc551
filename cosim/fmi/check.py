"""Validate any FMU with fmpy, try it the way the master runs it, and say what it can do.

`check_fmu` reports, for FMI 2.0 and 3.0 FMUs:
- the master's own validation (icpwb.cosim.fmi.fmu.read_description, the one `run` uses:
  problems there, then nothing else), and fmpy's stricter checks (ModelStructure,
  variable names) as notes, since neither the master nor fmpy's simulate needs them;
- which interfaces the master can run (Co-Simulation stepped as it is, Model Exchange
  integrated by the master), each tried in a child process
  (`python -m icpwb.cosim.fmi.check FMU cs|me`): loaded, initialised and stepped once
  through the master's own FMU classes, so an FMU that crashes or hangs there cannot
  take the checking process with it;
- the variables: causality, variability, type, unit and its SI base (from the FMU's
  UnitDefinitions; `undefined` when the unit has none, so it only matches by name),
  start value, description;
- what is refused, with the reason (array, Binary, Clock variables; String inputs and
  outputs; FMI 1.0; scheduled execution).

It returns problems (non-empty: the master cannot run the FMU, `icpwb fmu check` exits
1) and the printable report.
"""
from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

from fmpy import read_model_description, supported_platforms
from fmpy.validation import validate_fmu

PLATFORM = {"2": "linux64", "3": "x86_64-linux"}
PROBE_TIMEOUT_S = 60.0
INTERFACE_NAME = {"cs": "Co-Simulation", "me": "Model Exchange (integrated by the master)"}


def runnable(md) -> list[str]:
    """Why the master cannot run an FMU of this description at all ([] when it can)."""
    from icpwb.cosim.fmi.fmu import version_problem

    why = version_problem(md.fmiVersion)
    if why:
        return [why]
    if md.coSimulation is None and md.modelExchange is None:
        return ["neither Co-Simulation nor Model Exchange: scheduled execution is not supported"]
    return []


def interfaces(md) -> list[str]:
    """The interfaces the master can use, in the order `interface: auto` tries them."""
    return [k for k, there in (("cs", md.coSimulation), ("me", md.modelExchange)) if there is not None]


def probe(path: Path, interface: str = "auto", timeout_s: float = PROBE_TIMEOUT_S) -> list[str]:
    """Load, initialise and step the FMU once in a child process, through the master's
    classes; the problems seen, with what the FMU logged."""
    md = read_model_description(str(path), validate=False)
    plat = PLATFORM.get(md.fmiVersion[:1], "linux64")
    platforms = supported_platforms(str(path))
    if plat not in platforms and "linux64" not in platforms:  # fmpy names FMI 3 binaries linux64 too
        return [f"no binary for this platform ({plat}); the FMU has: "
                f"{', '.join(platforms) or 'none'}"]
    try:
        proc = subprocess.run([sys.executable, "-m", "icpwb.cosim.fmi.check", str(path), interface],
                              capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return [f"instantiating and taking one step did not return within {timeout_s:.0f} s"]
    if proc.returncode < 0:
        name = signal.Signals(-proc.returncode).name
        said = _said(proc.stdout)
        return [f"the FMU crashed ({name}) when instantiated or stepped{said}"]
    if proc.returncode != 0:
        lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("error: ")]
        reason = lines[-1][len("error: "):] if lines else proc.stderr.strip().splitlines()[-1:]
        said = _said(proc.stdout)
        return [f"instantiate / one step failed: {reason}" + (said if "the FMU logged" not in str(reason) else "")]
    return []


def _said(stdout: str) -> str:
    msgs = [ln[len("log: "):] for ln in stdout.splitlines() if ln.startswith("log: ")]
    return f"; the FMU logged: {msgs[-1]}" if msgs else ""


def _probe_child(path: str, interface: str) -> int:
    """Body of the child: the master's loading, initialisation and one step; every log
    message is printed as it comes (a crash then still shows the last one)."""
    import numpy as np

    from icpwb.cosim.fmi.types import carry_exact, on_bus
    from icpwb.cosim.fmi.fmu import MessageLog
    from icpwb.cosim.fmi.load import load_fmu

    store = MessageLog._store.__func__

    def printing(cls, target, status, message):
        text = message.decode(errors="replace") if isinstance(message, bytes) else str(message)
        print(f"log: [{status}] {text}", flush=True)
        store(cls, target, status, message)

    MessageLog._store = classmethod(printing)
    md = read_model_description(path, validate=False)
    step = None
    if md.coSimulation is not None and getattr(md.coSimulation, "fixedInternalStepSize", None):
        step = float(md.coSimulation.fixedInternalStepSize)
    if step is None and md.defaultExperiment and md.defaultExperiment.stepSize:
        step = float(md.defaultExperiment.stepSize)
    step = step or 1e-3
    unit = None
    try:
        unit = load_fmu(path, "probe", interface)
        names = [v.name for v in unit.variables.values() if v.causality == "output" and on_bus(v) is None]
        order: dict[str, int] = {"Real": 0}
        for n in names:
            order.setdefault(unit.port_key(unit.var(n)), len(order))
        names.sort(key=lambda n: order[unit.port_key(unit.var(n))])
        # every output read as `run` records it: 64-bit integers exact, into their cells
        cells = np.zeros(max(len(names), 1), dtype=np.uint64)
        port = unit.port(names, typed=cells)
        carry_exact(port, cells, np.arange(len(names)), inputs=False)
        unit.set_start({})
        unit.initialise(0.0)
        unit.exit_initialisation()
        port.get()
        unit.do_step(0.0, step)
        port.get()
    except Exception as exc:
        print(f"error: {type(exc).__name__}: {exc}".splitlines()[0], flush=True)
        return 1
    finally:
        if unit is not None:
            try:
                unit.close()
            except Exception:
                pass
    print(f"ok: {unit.label}, one step of {step:g} s", flush=True)
    return 0


def _si_base(units: dict, unit: str | None) -> str:
    if not unit:
        return ""
    d = units.get(unit)
    return d.base() if d is not None and d.defined else "undefined"


def describe(md) -> tuple[list[str], list[str]]:
    """(table rows, refusals) of an FMU's variables."""
    from icpwb.cosim.fmi.types import on_bus
    from icpwb.cosim.fmi.fmu import var_infos
    from icpwb.cosim.fmi.units import fmu_units

    units = fmu_units(md)
    header = ("name", "causality", "variability", "type", "unit", "SI", "start", "description")
    rows, refused = [header], []
    for v in var_infos(md).values():
        why = on_bus(v)
        if v.causality in ("input", "output") and why:
            refused.append(f"{v.name}: {why}")
        elif v.causality in ("parameter", "structuralParameter") and v.shape:
            refused.append(f"{v.name}: array variables are not supported (dimensions "
                           f"{'x'.join(map(str, v.shape))})")
        rows.append((v.name, v.causality or "", v.variability or "", v.type, v.unit or "",
                     _si_base(units, v.unit), "" if v.start is None else str(v.start),
                     v.description or ""))
    widths = [max(len(r[i]) for r in rows) for i in range(len(header) - 1)]
    lines = ["  " + "  ".join(c.ljust(w) for c, w in zip(r[:-1], widths)) + "  " + r[-1] for r in rows]
    return lines, refused


def connectable(md) -> list[str]:
    """One line each for the inputs and the outputs that can go on the bus, with units."""
    from icpwb.cosim.fmi.types import on_bus
    from icpwb.cosim.fmi.fmu import var_infos

    out = []
    for causality in ("input", "output"):
        vs = [v for v in var_infos(md).values() if v.causality == causality and on_bus(v) is None]
        items = [f"{v.name} [{v.unit}]" if v.unit else f"{v.name} ({v.type})" for v in vs]
        out.append(f"  connectable {causality}s: {', '.join(items) or 'none'}")
    return out


def check_fmu(path: Path) -> tuple[list[str], str]:
    """Return (problems that stop the master from running the FMU, a printable report)."""
    from icpwb.cosim.fmi.fmu import FMUError, read_description

    path = Path(path)
    if not path.is_file():
        return ["no such file"], ""
    try:  # the validator `run` uses: what it accepts passes here, what it refuses fails
        md = read_description(path)
    except FMUError as exc:
        return [str(exc).removeprefix(f"{path}: ")], ""
    try:  # fmpy's stricter checks (ModelStructure, variable names) are notes, as for fmpy's run
        strict = validate_fmu(str(path))
    except Exception as exc:  # fmpy raises many types on malformed archives
        strict = [f"{type(exc).__name__}: {exc}"]
    problems = runnable(md)
    if problems:
        return problems, ""
    found = {k: probe(path, k) for k in interfaces(md)}
    working = [k for k, p in found.items() if not p]
    if not working:
        return [p for ps in found.values() for p in ps], ""
    kinds = [k for k, v in (("CoSimulation", md.coSimulation), ("ModelExchange", md.modelExchange))
             if v is not None]
    token = md.instantiationToken if md.fmiVersion.startswith("3.") else md.guid
    lines = [f"{md.modelName} (FMI {md.fmiVersion}, {', '.join(kinds)}, "
             f"{'instantiationToken' if md.fmiVersion.startswith('3.') else 'guid'} {token})",
             f"  {md.description or ''}".rstrip() or "  (no description)"]
    for k, ps in found.items():
        default = " (the default)" if k == working[0] else ""
        state = "runs" + default if not ps else f"refused: {'; '.join(ps)}"
        lines.append(f"  master: interface {k}, {INTERFACE_NAME[k]}: {state}")
    cs = md.coSimulation
    if cs is not None and getattr(cs, "fixedInternalStepSize", None):
        lines.append(f"  note: plant.communication_step must be a whole multiple of the fixed "
                     f"internal step {cs.fixedInternalStepSize} s")
    if md.modelExchange is not None:
        lines.append(f"  note: Model Exchange: {md.numberOfContinuousStates} states, "
                     f"{md.numberOfEventIndicators} event indicators; solver settings per FMU "
                     f"(plant.fmus.<name>.solver)")
    lines += [f"  note: fmpy's strict validation (not needed to run): {p}".splitlines()[0]
              for p in strict]
    table, refused = describe(md)
    lines += connectable(md)
    lines += table
    lines += [f"  refused: {r}" for r in refused]
    return [], "\n".join(lines)


if __name__ == "__main__":
    sys.exit(_probe_child(sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else "auto"))
