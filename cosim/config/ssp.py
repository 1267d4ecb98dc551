"""SSP (System Structure and Parameterization 1.0): a plant read from, or written to, an .ssp.

Import (`plant: {ssp: system.ssp}`): the SSD is read with fmpy's `fmpy.ssp.ssd.read_ssd`
(schema-validated). Each FMU component of the top-level system becomes an entry of
`plant.fmus` (its FMU is extracted into a cache folder keyed by the SSP's sha256), its
inline or referenced parameter bindings (.ssv) become its `parameters`, and each
connection between two components becomes a connection, with its
`ssc:LinearTransformation` (factor, offset: read here, fmpy's reader looks for it under
the wrong namespace) and `suppressUnitConversion`. Entries the scenario itself gives
under `plant.fmus` (parameters, interface, solver) and `plant.connections` are merged
over the SSP's. Refused, with a message: nested systems, signal dictionaries, components
that are not FMUs, connections to the system's own connectors, parameter mappings.

Export (`icpwb export-ssp SCENARIO [--out FILE]`): the plant of a scenario as an .ssp:
the FMUs under resources/, a connector per connected variable (with its type and unit),
the connections (a LinearTransformation where the scenario gives factor or offset),
parameters and constant inputs as inline parameter bindings (FMU variable names, as the
standard says for components), the units the connectors use, the duration as the
DefaultExperiment. How the master runs the plant goes into `org.icp-workbench.cosim`
annotations (elements in the urn:icp-workbench namespace): the communication step on the
SSD (`<Cosim communicationStep=...>`), each FMU's interface and Model Exchange solver on
its component (`<Component interface="me"><Solver method="rk4" step=.../></Component>`).
Import reads them back (the scenario's own values win), so a plant exported and read
back runs with the same interface, solver and step: the same traces to the last bit.
Other tools ignore them, as the standard asks of unknown annotation types.

fmpy's own `simulate_ssp` runs such a file. It differs from the master in ways the
standard leaves open or fmpy simplifies: it steps the components in Jacobi fashion (each
sees the others' outputs of the previous step), starts every connector at 0, ignores
parameter bindings (they are passed to it as a parameter set), linear transformations
and unit conversions, and labels each row with the time at the start of its step.
"""
from __future__ import annotations

import os
import shutil
import tempfile
import zipfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

from icpwb.cosim.fmi.archive import check_archive
from icpwb.errors import ConfigError

NS = {"ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}
FMU_TYPE = "application/x-fmu-sharedlibrary"
ANNOTATION = "org.icp-workbench.cosim"
OWN_NS = "urn:icp-workbench"  # the namespace of the workbench's elements inside its annotations


class SSPError(ConfigError):
    """An SSP file the workbench cannot read or write; the message names it."""


def cache_dir() -> Path:
    return Path(os.environ.get("ICPWB_SSP_CACHE", Path(tempfile.gettempdir()) / "icpwb-ssp"))


def _value(p):
    """A parameter of fmpy's ParameterSet as the scenario writes it."""
    if p.type == "Real":
        return float(p.value)
    if p.type == "Integer":
        return int(p.value)
    if p.type == "Boolean":
        return str(p.value).strip().lower() in ("true", "1")
    if p.type in ("String", "Enumeration"):
        return str(p.value)
    raise SSPError(f"parameter '{p.name}': {p.type} values are not supported")


def _ssd_root(ssp: Path):
    """The SSD's XML root (lxml), for what fmpy's reader does not keep."""
    from lxml import etree

    with zipfile.ZipFile(ssp) as z:
        return etree.fromstring(z.read("SystemStructure.ssd"))


def _ours(parent, tag: str):
    """The workbench's own element `tag` under parent's ssd:Annotations (None: absent)."""
    for a in parent.findall("ssd:Annotations/ssc:Annotation", NS):
        if a.get("type") == ANNOTATION:
            el = a.find(f"{{{OWN_NS}}}{tag}")
            if el is not None:
                return el
    return None


_SOLVER_FIELDS = {"method": str, "rtol": float, "atol": float, "max_step": float, "step": float,
                  "max_num_steps": int}


def _annotations(ssp: Path, root) -> tuple[dict[str, dict], dict]:
    """The workbench's annotations: component name -> {interface, solver}, and the plant's
    own settings ({communication_step}), as `export_ssp` writes them."""
    comps: dict[str, dict] = {}
    system = root.find("ssd:System", NS)
    for c in system.findall("ssd:Elements/ssd:Component", NS):
        el = _ours(c, "Component")
        if el is None:
            continue
        entry: dict = {}
        if el.get("interface"):
            entry["interface"] = el.get("interface")
        solver = el.find(f"{{{OWN_NS}}}Solver")
        if solver is not None:
            try:
                entry["solver"] = {k: _SOLVER_FIELDS[k](v) for k, v in solver.attrib.items()}
            except (KeyError, ValueError) as exc:
                raise SSPError(f"{ssp.name}: component '{c.get('name')}': solver annotation "
                               f"{dict(solver.attrib)} is not readable ({type(exc).__name__}: {exc})") from None
        comps[c.get("name")] = entry
    plant: dict = {}
    cosim = _ours(root, "Cosim")
    if cosim is not None and cosim.get("communicationStep"):
        try:
            plant["communication_step"] = float(cosim.get("communicationStep"))
        except ValueError:
            raise SSPError(f"{ssp.name}: communicationStep {cosim.get('communicationStep')!r} is "
                           f"not a number") from None
    return comps, plant


def _transformations(ssp: Path, root) -> dict[tuple, dict]:
    """(startElement, startConnector, endElement, endConnector) -> {factor, offset,
    suppress}, read from the SSD directly."""
    out = {}
    system = root.find("ssd:System", NS)
    for c in system.findall("ssd:Connections/ssd:Connection", NS):
        key = (c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector"))
        t = c.find("ssc:LinearTransformation", NS)
        if t is None:
            t = c.find("ssd:LinearTransformation", NS)
        entry = {"factor": float(t.get("factor", 1.0)) if t is not None else 1.0,
                 "offset": float(t.get("offset", 0.0)) if t is not None else 0.0,
                 "suppress": c.get("suppressUnitConversion", "false") == "true"}
        for other in ("BooleanMappingTransformation", "IntegerMappingTransformation",
                      "EnumerationMappingTransformation"):
            if c.find(f"ssc:{other}", NS) is not None:
                raise SSPError(f"{ssp.name}: connection {key[0]}.{key[1]} -> {key[2]}.{key[3]}: "
                               f"{other} is not supported")
        out[key] = entry
    return out


def read_plant(ssp: Path) -> dict:
    """The plant mapping ({fmus, connections}) an SSP file describes."""
    from fmpy.ssp.ssd import Component, System, read_ssd

    ssp = Path(ssp)
    if not ssp.is_file():
        raise SSPError(f"{ssp}: no such SSP file")
    if not zipfile.is_zipfile(ssp):
        raise SSPError(f"{ssp}: not an SSP (the file is not a zip archive)")
    try:
        check_archive(ssp, "SSP")
    except ValueError as exc:
        raise SSPError(str(exc)) from None
    try:
        ssd = read_ssd(str(ssp))
    except Exception as exc:
        lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
        raise SSPError(f"{ssp.name}: invalid SystemStructure.ssd ({'; '.join(lines[:2])})") from None
    from icpwb.cosim.fmi.fmu import sha256

    system = ssd.system
    target = cache_dir() / sha256(ssp)[:16]
    if not (target / ".complete").exists():
        if target.exists():  # an extraction that did not finish
            shutil.rmtree(target, ignore_errors=True)
        tmp = Path(tempfile.mkdtemp(prefix="extract-", dir=_mkdir(cache_dir())))
        with zipfile.ZipFile(ssp) as z:
            z.extractall(tmp)
        (tmp / ".complete").touch()
        try:
            os.replace(tmp, target)
        except OSError:  # another process extracted it first
            shutil.rmtree(tmp, ignore_errors=True)
    fmus: dict[str, dict] = {}
    for el in system.elements:
        if isinstance(el, System):
            raise SSPError(f"{ssp.name}: nested system '{el.name}' is not supported (flatten it)")
        if not isinstance(el, Component):
            raise SSPError(f"{ssp.name}: element '{el.name}' ({type(el).__name__}) is not supported")
        if el.type not in (None, FMU_TYPE) or not el.source or not el.source.lower().endswith(".fmu"):
            raise SSPError(f"{ssp.name}: component '{el.name}' is not an FMU ({el.type or el.source})")
        params: dict = {}
        for binding in el.parameterBindings:
            if any(m.mappingEntries for m in binding.parameterMapping):
                raise SSPError(f"{ssp.name}: component '{el.name}': parameter mappings are not supported")
            for ps in binding.parameterValues:
                for p in ps.parameters:
                    name = p.name
                    for prefix in (binding.prefix, f"{el.name}."):
                        if prefix and name.startswith(prefix):
                            name = name[len(prefix):]
                    params[name] = _value(p)
        path = target / el.source
        if not path.is_file():
            raise SSPError(f"{ssp.name}: component '{el.name}': {el.source} is not in the archive")
        fmus[el.name] = {"path": str(path), **({"parameters": params} if params else {})}
    for binding in system.parameterBindings:
        for ps in binding.parameterValues:
            for p in ps.parameters:
                comp, _, var = p.name.partition(".")
                if comp not in fmus or not var:
                    raise SSPError(f"{ssp.name}: system parameter '{p.name}' names no component variable")
                fmus[comp].setdefault("parameters", {})[var] = _value(p)
    root = _ssd_root(ssp)
    own, settings = _annotations(ssp, root)
    for name, entry in own.items():
        if name in fmus:
            fmus[name] |= entry
    trans = _transformations(ssp, root)
    connections = []
    for c in system.connections:
        if c.startElement is None or c.endElement is None:
            raise SSPError(f"{ssp.name}: connection {c.startElement or '(system)'}.{c.startConnector} -> "
                           f"{c.endElement or '(system)'}.{c.endConnector}: connections to the system's own "
                           f"connectors are not supported")
        t = trans.get((c.startElement, c.startConnector, c.endElement, c.endConnector), {})
        conn: dict = {"from": f"{c.startElement}.{c.startConnector}", "to": f"{c.endElement}.{c.endConnector}"}
        if t.get("factor", 1.0) != 1.0:
            conn["factor"] = t["factor"]
        if t.get("offset", 0.0) != 0.0:
            conn["offset"] = t["offset"]
        if t.get("suppress"):
            conn["convert_units"] = False
        connections.append(conn if len(conn) > 2 else f"{conn['from']} -> {conn['to']}")
    if not fmus:
        raise SSPError(f"{ssp.name}: the system has no FMU components")
    return {"fmus": fmus, "connections": connections, **settings}


def _mkdir(p: Path) -> Path:
    p.mkdir(parents=True, exist_ok=True)
    return p


def expand_plant(plant: dict, base_dir: Path) -> dict:
    """`plant` with its `ssp` key replaced by what the SSP file describes; the scenario's
    own fmus entries and connections are merged over it."""
    plant = dict(plant)
    ref = plant["ssp"]
    if not isinstance(ref, str):
        raise SSPError(f"a path to an .ssp file is expected, got {ref!r}")
    if not isinstance(plant.get("fmus") or {}, dict) or not isinstance(plant.get("connections") or [], list):
        raise SSPError("plant.fmus must be a mapping and plant.connections a list to merge over the SSP")
    path = Path(ref).expanduser()
    path = path if path.is_absolute() else Path(base_dir) / path
    got = read_plant(path)
    fmus = {name: dict(spec) for name, spec in got["fmus"].items()}
    for name, spec in (plant.get("fmus") or {}).items():
        if name in fmus and isinstance(spec, dict):
            params = {**fmus[name].get("parameters", {}), **(spec.get("parameters") or {})}
            fmus[name] |= {k: v for k, v in spec.items() if k != "parameters"}
            if params:
                fmus[name]["parameters"] = params
        else:
            fmus[name] = spec
    plant["fmus"] = fmus
    plant["connections"] = got["connections"] + list(plant.get("connections") or [])
    if "communication_step" in got:  # the scenario's own step wins
        plant.setdefault("communication_step", got["communication_step"])
    return plant


# ------------------------------------------------------------------------- export
_SSC_TYPE = {"Real": "Real", "Float64": "Real", "Float32": "Real", "Boolean": "Boolean",
             "String": "String", "Enumeration": "Enumeration"}


def _ssc_type(v) -> str:
    return _SSC_TYPE.get(v.type, "Integer" if v.kind == "Integer" else v.type)


def _param_xml(v, value) -> str:
    from icpwb.cosim.fmi.types import check_value

    checked = check_value(v, value)
    if isinstance(checked, str):
        raise SSPError(f"parameter '{v.name}' = {value!r}: {checked}")
    kind, val = checked
    if kind == "Enumeration":
        names = {i: n for n, i in v.items}
        text = names.get(val, str(val))
    elif kind == "Boolean":
        text = "true" if val else "false"
    elif kind == "Real":
        text = repr(float(val))
    else:
        text = str(val)
    typ = {"Real": "Real", "Integer": "Integer", "Boolean": "Boolean", "String": "String",
           "Enumeration": "Enumeration"}[kind]
    return f'<ssv:Parameter name={quoteattr(v.name)}><ssv:{typ} value={quoteattr(text)}/></ssv:Parameter>'


def _component_annotation(spec) -> str:
    """How the master runs this FMU (interface, Model Exchange solver) as an SSD
    annotation, which `read_plant` reads back ("" when the FMU runs with the defaults)."""
    if spec.interface == "auto" and spec.solver is None:
        return ""
    solver = ""
    if spec.solver is not None:
        attrs = " ".join(f"{k}={quoteattr(v if isinstance(v, str) else repr(v))}"
                         for k, v in spec.solver.model_dump(exclude_none=True).items())
        solver = f"<Solver {attrs}/>"
    return (f'        <ssd:Annotations><ssc:Annotation type="{ANNOTATION}"><Component xmlns="{OWN_NS}" '
            f'interface="{spec.interface}">{solver}</Component></ssc:Annotation></ssd:Annotations>\n')


def export_ssp(loaded, out: Path, paths: dict[str, Path] | None = None) -> Path:
    """Write the plant of a scenario as an .ssp file (see the module docstring)."""
    from icpwb.cosim.fmi.fmu import read_description, var_infos
    from .names import split_channel
    from icpwb.cosim.fmi.units import fmu_units

    sc = loaded.scenario
    plant = sc.plant
    if paths is None:
        from .plant import fmu_paths

        paths = fmu_paths(loaded)
    infos, units = {}, {}
    for name in plant.fmus:
        md = read_description(paths[name])
        infos[name], units[name] = var_infos(md), fmu_units(md)
    connectors: dict[str, dict[str, str]] = {name: {} for name in plant.fmus}
    for link in plant.link_specs:
        for ch, kind in ((link.src, "output"), (link.dst, "input")):
            f, v = split_channel(ch)
            if v not in infos[f]:
                raise SSPError(f"{ch}: no variable '{v}' in {paths[f].name}")
            connectors[f][v] = kind
    for ch in plant.record or []:
        f, v = split_channel(ch)
        if v in infos[f] and infos[f][v].causality == "output":
            connectors[f].setdefault(v, "output")
    used_units: dict[str, object] = {}
    comps = []
    for name, spec in plant.fmus.items():
        rows = []
        for v, kind in connectors[name].items():
            var = infos[name][v]
            unit = f" unit={quoteattr(var.unit)}" if var.unit and _ssc_type(var) == "Real" else ""
            if unit and var.unit in units[name] and units[name][var.unit].defined:
                used_units.setdefault(var.unit, units[name][var.unit])
            rows.append(f'          <ssd:Connector name={quoteattr(v)} kind="{kind}"><ssc:{_ssc_type(var)}{unit}/>'
                        f'</ssd:Connector>')
        values = dict(spec.parameters)
        values |= {split_channel(ch)[1]: val for ch, val in plant.inputs.items() if split_channel(ch)[0] == name}
        params = [_param_xml(infos[name][p], val) for p, val in values.items()]
        binding = ""
        if params:
            binding = ("        <ssd:ParameterBindings>\n          <ssd:ParameterBinding>\n"
                       "            <ssd:ParameterValues>\n"
                       f'              <ssv:ParameterSet version="1.0" name={quoteattr(name)}>\n'
                       "                <ssv:Parameters>\n"
                       + "".join(f"                  {p}\n" for p in params)
                       + "                </ssv:Parameters>\n              </ssv:ParameterSet>\n"
                       "            </ssd:ParameterValues>\n          </ssd:ParameterBinding>\n"
                       "        </ssd:ParameterBindings>\n")
        conn_xml = ("        <ssd:Connectors>\n" + "\n".join(rows) + "\n        </ssd:Connectors>\n") if rows else ""
        comps.append(f'      <ssd:Component name={quoteattr(name)} type="{FMU_TYPE}" '
                     f'source="resources/{name}.fmu">\n{conn_xml}{binding}{_component_annotation(spec)}'
                     f'      </ssd:Component>\n')
    links = []
    for link in plant.link_specs:
        a, av = split_channel(link.src)
        b, bv = split_channel(link.dst)
        attrs = f'startElement="{a}" startConnector={quoteattr(av)} endElement="{b}" endConnector={quoteattr(bv)}'
        if not link.convert_units:
            attrs += ' suppressUnitConversion="true"'
        if link.round:
            raise SSPError(f"connection {link.text}: round: {link.round} cannot be written to SSP 1.0")
        if (link.factor, link.offset) != (1.0, 0.0):
            links.append(f"      <ssd:Connection {attrs}><ssc:LinearTransformation factor=\"{link.factor!r}\" "
                         f"offset=\"{link.offset!r}\"/></ssd:Connection>\n")
        else:
            links.append(f"      <ssd:Connection {attrs}/>\n")
    unit_rows = []
    from icpwb.models_fmu.units import BASE

    for uname, u in used_units.items():
        attrs = " ".join(f'{b}="{e}"' for b, e in zip(BASE, u.exponents) if e)
        attrs += f' factor="{u.factor!r}"' if u.factor != 1.0 else ""
        attrs += f' offset="{u.offset!r}"' if u.offset != 0.0 else ""
        unit_rows.append(f"    <ssc:Unit name={quoteattr(uname)}><ssc:BaseUnit {attrs}/></ssc:Unit>\n")
    ssd = ('<?xml version="1.0" encoding="UTF-8"?>\n'
           f'<ssd:SystemStructureDescription xmlns:ssc="{NS["ssc"]}" xmlns:ssd="{NS["ssd"]}" '
           f'xmlns:ssv="{NS["ssv"]}" version="1.0" name={quoteattr(sc.name)} '
           f'generationTool="icp-workbench icpwb export-ssp">\n'
           f'  <ssd:System name={quoteattr(sc.name)}>\n    <ssd:Elements>\n' + "".join(comps)
           + "    </ssd:Elements>\n"
           + ("    <ssd:Connections>\n" + "".join(links) + "    </ssd:Connections>\n" if links else "")
           + "  </ssd:System>\n"
           + ("  <ssd:Units>\n" + "".join(unit_rows) + "  </ssd:Units>\n" if unit_rows else "")
           + f'  <ssd:DefaultExperiment startTime="0.0" stopTime="{sc.duration!r}"/>\n'
           + f'  <ssd:Annotations><ssc:Annotation type="{ANNOTATION}"><Cosim xmlns="{OWN_NS}" '
             f'communicationStep="{plant.communication_step!r}" coupling="Gauss-Seidel, in the order of '
             f'the components"/></ssc:Annotation></ssd:Annotations>\n'
           + "</ssd:SystemStructureDescription>\n")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", ssd)
        for name in plant.fmus:
            z.write(paths[name], f"resources/{name}.fmu")
    os.replace(tmp, out)
    try:
        from fmpy.ssp.ssd import read_ssd

        read_ssd(str(out))  # schema validation of what was written
    except Exception as exc:
        raise SSPError(f"{out}: the written SSD does not validate: {str(exc).splitlines()[:3]}") from None
    return out
