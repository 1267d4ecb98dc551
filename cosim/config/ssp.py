"""SSP (System Structure and Parameterization 1.0): a plant read from, or written to, an .ssp.

Import (`plant: {ssp: system.ssp}`): SSP 1.0 (as fmpy and libcosim write it) and SSP 2.0
(`version="2.0"`, as OMSimulator 3 writes it; the published 2.0 schema keeps the SSP1
namespaces and adds the FMI 3 value types). The SSD is read with lxml; a 1.x document
(SSD and each .ssv it references) is first validated with fmpy's SSP 1.0 schemas, a 2.0
document is checked by this reader (fmpy bundles no 2.0 schema). Each FMU component of the
top-level system becomes an entry of `plant.fmus` (its FMU is extracted into a cache
folder keyed by the SSP's sha256), with its `implementation` (ModelExchange -> interface
me, CoSimulation -> cs); its inline or referenced parameter bindings (.ssv, any SSP 2.0
value type) become its `parameters`. System-level bindings set component parameters,
named `Component.variable`, or give the system's own connectors a value (a parameter,
or an input's start value, as OMSimulator writes them), which their connections pass
on, after their LinearTransformation, as start values of the component variables they
end at. Each
connection between two components becomes a connection, with its
`ssc:LinearTransformation` (factor, offset) and `suppressUnitConversion`. The
communication step is read from the workbench's annotation, else libcosim's
osp:FixedStepAlgorithm baseStepSize or OMSimulator's oms:SimulationInformation stepSize.
Entries the scenario itself gives under `plant.fmus` (parameters, interface, solver),
`plant.connections` and `plant.communication_step` are merged over the SSP's. Refused,
with a message: nested systems, signal dictionaries, components that are not FMUs,
connections to the system's own input/output connectors, parameter mappings, mapping
transformations.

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


_SSV_KIND = {"Real": float, "Float64": float, "Float32": float, "Integer": int, "Int8": int,
             "UInt8": int, "Int16": int, "UInt16": int, "Int32": int, "UInt32": int, "Int64": int,
             "UInt64": int, "Boolean": bool, "String": str, "Enumeration": str}


def _value(ssp: Path, p) -> tuple[str, object]:
    """(name, value) of an ssv:Parameter element, as the scenario writes it."""
    name = p.get("name")
    for child in p:
        if not isinstance(child.tag, str) or not child.tag.startswith(f"{{{NS['ssv']}}}"):
            continue
        typ = child.tag.split("}", 1)[1]
        if typ not in _SSV_KIND:
            raise SSPError(f"{ssp.name}: parameter '{name}': {typ} values are not supported")
        text = child.get("value")
        if text is None:
            raise SSPError(f"{ssp.name}: parameter '{name}': its {typ} has no value")
        conv = _SSV_KIND[typ]
        if conv is bool:
            if text.strip() not in ("true", "false", "1", "0"):
                raise SSPError(f"{ssp.name}: parameter '{name}': {text!r} is not a valid {typ}")
            return name, text.strip() in ("true", "1")
        if conv is str:
            return name, text
        try:
            return name, conv(text.strip())
        except ValueError:
            raise SSPError(f"{ssp.name}: parameter '{name}': {text!r} is not a valid {typ}") from None
    raise SSPError(f"{ssp.name}: parameter '{name}' has no value element")


def _validate(ssp: Path, root, schema: str, what: str) -> None:
    """Schema-validate an SSP 1.0 document with fmpy's schemas (an SSP 2.0 document is
    checked by the reader itself: fmpy bundles only the 1.0 schemas)."""
    from fmpy.ssp.ssd import validate_tree

    try:
        validate_tree(root, schema)
    except Exception as exc:
        lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
        raise SSPError(f"{ssp.name}: invalid {what} ({'; '.join(lines[:2])})") from None


def _xml(ssp: Path, member: str, what: str):
    """The parsed XML of one member of the archive."""
    from lxml import etree

    with zipfile.ZipFile(ssp) as z:
        try:
            data = z.read(member)
        except KeyError:
            raise SSPError(f"{ssp.name}: {what} {member} is not in the archive") from None
    try:
        return etree.fromstring(data)
    except etree.XMLSyntaxError as exc:
        raise SSPError(f"{ssp.name}: {member} is not well-formed XML ({exc})") from None


def _version(ssp: Path, root, what: str) -> str:
    """The document's SSP version: 1.x (validated with fmpy's SSP 1.0 schemas) or 2.0
    (OMSimulator 3 writes it; the published SSP 2.0 schema keeps the SSP1 namespaces)."""
    v = root.get("version") or ""
    if not (v.startswith("1.") or v == "2.0"):
        raise SSPError(f"{ssp.name}: {what} version {v!r} is not supported (1.x or 2.0)")
    return v


def _bindings(ssp: Path, element, what: str) -> dict[str, object]:
    """The parameters bound on an SSD element (inline or in a referenced .ssv), names with
    the binding's prefix removed; parameter mappings are refused."""
    out: dict[str, object] = {}
    for b in element.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        if b.find("ssd:ParameterMapping", NS) is not None:
            raise SSPError(f"{ssp.name}: {what}: parameter mappings are not supported")
        sets = b.findall("ssd:ParameterValues/ssv:ParameterSet", NS)
        if b.get("source"):
            src = b.get("source").split("#", 1)[0]
            doc = _xml(ssp, src, "parameter values")
            if _version(ssp, doc, src).startswith("1."):
                _validate(ssp, doc, "SystemStructureParameterValues.xsd", src)
            sets.append(doc)
        prefix = b.get("prefix") or ""
        for ps in sets:
            for p in ps.findall("ssv:Parameters/ssv:Parameter", NS):
                name, value = _value(ssp, p)
                out[name[len(prefix):] if prefix and name.startswith(prefix) else name] = value
    return out


def _extract(ssp: Path) -> Path:
    """The SSP extracted once into the cache (keyed by its sha256)."""
    from icpwb.cosim.fmi.fmu import sha256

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
    return target


_IMPLEMENTATION = {"any": "auto", "CoSimulation": "cs", "ModelExchange": "me"}


def _components(ssp: Path, system, target: Path) -> dict[str, dict]:
    """name -> plant.fmus entry of each FMU component of the system."""
    fmus: dict[str, dict] = {}
    elements = system.find("ssd:Elements", NS)
    for el in (elements if elements is not None else []):
        if not isinstance(el.tag, str):  # a comment
            continue
        kind, name = el.tag.split("}", 1)[-1], el.get("name")
        if kind == "System":
            raise SSPError(f"{ssp.name}: nested system '{name}' is not supported (flatten it)")
        if kind != "Component":
            raise SSPError(f"{ssp.name}: element '{name}' ({kind}) is not supported")
        source, typ = el.get("source") or "", el.get("type")
        if typ not in (None, FMU_TYPE) or not source.lower().endswith(".fmu"):
            raise SSPError(f"{ssp.name}: component '{name}' is not an FMU ({typ or source})")
        params = {k.removeprefix(f"{name}."): v for k, v in _bindings(ssp, el, f"component '{name}'").items()}
        path = target / source
        if not path.is_file():
            raise SSPError(f"{ssp.name}: component '{name}': {source} is not in the archive")
        fmus[name] = {"path": str(path), **({"parameters": params} if params else {})}
        impl = _IMPLEMENTATION.get(el.get("implementation") or "any")
        if impl is None:
            raise SSPError(f"{ssp.name}: component '{name}': implementation {el.get('implementation')!r} "
                           f"is not supported (any, CoSimulation, ModelExchange)")
        if impl != "auto":
            fmus[name]["interface"] = impl
    if not fmus:
        raise SSPError(f"{ssp.name}: the system has no FMU components")
    return fmus


def _system_parameters(ssp: Path, system, fmus: dict[str, dict]) -> dict[str, object]:
    """Apply the system-level bindings: a value named `Comp.var` goes to that component;
    a value of one of the system's own connectors (a parameter, or an input's start value,
    as OMSimulator writes them) is returned: its connections pass it on."""
    sname = system.get("name")
    own_names = {c.get("name") for c in system.findall("ssd:Connectors/ssd:Connector", NS)}
    own: dict[str, object] = {}
    for pname, value in _bindings(ssp, system, f"system '{sname}'").items():
        comp, _, var = pname.partition(".")
        if pname in own_names:
            own[pname] = value
        elif comp in fmus and var:
            fmus[comp].setdefault("parameters", {})[var] = value
        elif comp == sname and var in own_names:  # named with the system, as OMSimulator does
            own[var] = value
        else:
            raise SSPError(f"{ssp.name}: system parameter '{pname}' names no component variable "
                           f"and no connector of the system")
    return own


def _transformation(ssp: Path, c, text: str) -> dict:
    """{factor, offset} of a connection's LinearTransformation (identity without one);
    the mapping transformations are refused."""
    t = c.find("ssc:LinearTransformation", NS)
    if t is None:
        t = c.find("ssd:LinearTransformation", NS)  # where fmpy's reader looks for it
    for other in ("BooleanMappingTransformation", "IntegerMappingTransformation",
                  "EnumerationMappingTransformation"):
        if c.find(f"ssc:{other}", NS) is not None:
            raise SSPError(f"{ssp.name}: connection {text}: {other} is not supported")
    try:
        return {"factor": float(t.get("factor", 1.0)) if t is not None else 1.0,
                "offset": float(t.get("offset", 0.0)) if t is not None else 0.0}
    except ValueError:
        raise SSPError(f"{ssp.name}: connection {text}: LinearTransformation {dict(t.attrib)} "
                       f"is not numeric") from None


def _connections(ssp: Path, system, fmus: dict[str, dict], own: dict[str, object]) -> list:
    """The plant's connections; a connection from a system parameter connector sets the
    component parameter it ends at (after its LinearTransformation)."""
    out = []
    for c in system.findall("ssd:Connections/ssd:Connection", NS):
        a, av, b, bv = (c.get("startElement") or None, c.get("startConnector"),
                        c.get("endElement") or None, c.get("endConnector"))  # "" also: the system
        text = f"{a or '(system)'}.{av} -> {b or '(system)'}.{bv}"
        t = _transformation(ssp, c, text)
        if a is None and av in own and b in fmus:
            value = own[av]
            if (t["factor"], t["offset"]) != (1.0, 0.0):
                value = t["factor"] * float(value) + t["offset"]
            fmus[b].setdefault("parameters", {})[bv] = value
            continue
        if a is None or b is None:
            raise SSPError(f"{ssp.name}: connection {text}: connections to the system's own "
                           f"connectors are not supported")
        if a not in fmus or b not in fmus:
            raise SSPError(f"{ssp.name}: connection {text}: no component '{a if a not in fmus else b}'")
        conn: dict = {"from": f"{a}.{av}", "to": f"{b}.{bv}"}
        if t["factor"] != 1.0:
            conn["factor"] = t["factor"]
        if t["offset"] != 0.0:
            conn["offset"] = t["offset"]
        if c.get("suppressUnitConversion", "false") == "true":
            conn["convert_units"] = False
        out.append(conn if len(conn) > 2 else f"{conn['from']} -> {conn['to']}")
    return out


OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
OMS_NS = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"


def _foreign_step(root, system) -> float | None:
    """The communication step other tools annotate: libcosim's osp:FixedStepAlgorithm
    baseStepSize (under the DefaultExperiment), OMSimulator's oms:SimulationInformation
    or oms:FixedStepMaster stepSize (under the system); None when none is there."""
    found = [(el, "baseStepSize") for el in root.iter(f"{{{OSP_NS}}}FixedStepAlgorithm")]
    found += [(el, "stepSize") for tag in ("SimulationInformation", "FixedStepMaster")
              for el in system.iter(f"{{{OMS_NS}}}{tag}")]
    for el, attr in found:
        if el.get(attr):
            try:
                return float(el.get(attr))
            except ValueError:
                raise SSPError(f"communication step {attr}={el.get(attr)!r} is not a number") from None
    return None


def read_plant(ssp: Path) -> dict:
    """The plant mapping ({fmus, connections}, and communication_step when the SSP gives
    one) an SSP file describes: SSP 1.0 (fmpy, libcosim) or 2.0 (OMSimulator 3)."""
    ssp = Path(ssp)
    if not ssp.is_file():
        raise SSPError(f"{ssp}: no such SSP file")
    if not zipfile.is_zipfile(ssp):
        raise SSPError(f"{ssp}: not an SSP (the file is not a zip archive)")
    try:
        check_archive(ssp, "SSP")
    except ValueError as exc:
        raise SSPError(str(exc)) from None
    root = _xml(ssp, "SystemStructure.ssd", "the system structure")
    if root.tag != f"{{{NS['ssd']}}}SystemStructureDescription":
        raise SSPError(f"{ssp.name}: invalid SystemStructure.ssd (its root is {root.tag}, not "
                       f"ssd:SystemStructureDescription)")
    if _version(ssp, root, "SystemStructure.ssd").startswith("1."):
        _validate(ssp, root, "SystemStructureDescription.xsd", "SystemStructure.ssd")
    system = root.find("ssd:System", NS)
    if system is None:
        raise SSPError(f"{ssp.name}: invalid SystemStructure.ssd (no ssd:System)")
    fmus = _components(ssp, system, _extract(ssp))
    own = _system_parameters(ssp, system, fmus)
    annotated, settings = _annotations(ssp, root)
    for name, entry in annotated.items():
        if name in fmus:
            fmus[name] |= entry
    connections = _connections(ssp, system, fmus, own)
    if "communication_step" not in settings:
        try:
            step = _foreign_step(root, system)
        except SSPError as exc:
            raise SSPError(f"{ssp.name}: {exc}") from None
        if step is not None:
            settings["communication_step"] = step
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
