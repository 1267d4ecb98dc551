"""Validate any FMU with fmpy and describe its interface."""
from __future__ import annotations

import zipfile
from pathlib import Path

from fmpy import read_model_description
from fmpy.validation import validate_fmu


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
