"""Validate any FMU with fmpy, try it (instantiate, one step) and describe its interface.

The try runs in a child process (`python -m models_fmu.inspect FMU`): an FMU that
crashes or hangs there cannot take the checking process with it.
"""
from __future__ import annotations

import signal
import subprocess
import sys
import zipfile
from pathlib import Path

from fmpy import read_model_description, supported_platforms
from fmpy.validation import validate_fmu

PLATFORM = "linux64"
PROBE_TIMEOUT_S = 60.0


def runnable(md) -> list[str]:
    """Why the master cannot run an FMU of this description ([] when it can)."""
    if md.fmiVersion != "2.0":
        return [f"FMI {md.fmiVersion}: the master runs FMI 2.0 Co-Simulation FMUs"]
    if md.coSimulation is None:
        return ["Model Exchange only: the master runs FMI 2.0 Co-Simulation FMUs"]
    return []


def probe(path: Path, timeout_s: float = PROBE_TIMEOUT_S) -> list[str]:
    """Instantiate the FMU in a child process and take one step; the problems seen, with
    what the FMU logged."""
    platforms = supported_platforms(str(path))
    if PLATFORM not in platforms:
        return [f"no binary for this platform ({PLATFORM}); the FMU has: "
                f"{', '.join(platforms) or 'none'}"]
    try:
        proc = subprocess.run([sys.executable, "-m", "models_fmu.inspect", str(path)],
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
        return [f"instantiate / one step failed: {reason}{_said(proc.stdout)}"]
    return []


def _said(stdout: str) -> str:
    msgs = [ln[len("log: "):] for ln in stdout.splitlines() if ln.startswith("log: ")]
    return f"; the FMU logged: {msgs[-1]}" if msgs else ""


def _probe_child(path: str) -> int:
    """Body of the child: one step through fmpy, every log message printed as it comes."""
    from fmpy import simulate_fmu

    def logger(component, instance, status, category, message):
        text = message.decode(errors="replace") if isinstance(message, bytes) else str(message)
        print(f"log: [{status}] {text}", flush=True)

    md = read_model_description(path, validate=False)
    step = (md.defaultExperiment.stepSize if md.defaultExperiment and
            md.defaultExperiment.stepSize else None) or 1e-3
    try:
        simulate_fmu(path, validate=False, stop_time=float(step), output_interval=float(step),
                     fmi_type="CoSimulation" if md.coSimulation else "ModelExchange",
                     logger=logger, debug_logging=False)
    except Exception as exc:
        print(f"error: {type(exc).__name__}: {exc}".splitlines()[0], flush=True)
        return 1
    return 0


def check_fmu(path: Path) -> tuple[list[str], str]:
    """Return (problems found by fmpy's validation, a printable interface table)."""
    path = Path(path)
    if not path.is_file():
        return [f"{path}: no such file"], ""
    try:
        problems = validate_fmu(str(path))
    except zipfile.BadZipFile:
        return ["not an FMU: the file is not a zip archive"], ""
    except Exception as exc:  # fmpy raises many types on malformed archives
        return [f"not a readable FMU: {type(exc).__name__}: {exc}"], ""
    if problems:
        return problems, ""
    md = read_model_description(str(path))
    problems = runnable(md) + probe(path)
    if problems:
        return problems, ""
    kinds = [k for k, v in (("CoSimulation", md.coSimulation), ("ModelExchange", md.modelExchange))
             if v is not None]
    lines = [f"{md.modelName} (FMI {md.fmiVersion}, {', '.join(kinds)}, guid {md.guid})",
             f"  {md.description or ''}".rstrip()]
    header = ("name", "causality", "variability", "type", "unit", "start", "description")
    rows = [header]
    for v in md.modelVariables:
        rows.append((v.name, v.causality, v.variability, v.type, v.unit or "",
                     "" if v.start is None else str(v.start), v.description or ""))
    widths = [max(len(r[i]) for r in rows) for i in range(len(header) - 1)]
    for r in rows:
        lines.append("  " + "  ".join(c.ljust(w) for c, w in zip(r[:-1], widths)) + "  " + r[-1])
    return [], "\n".join(lines)


if __name__ == "__main__":
    sys.exit(_probe_child(sys.argv[1]))
