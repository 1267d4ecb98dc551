"""SSP import of files written the way OMSimulator 3 and libcosim write them.

The parts are the Modelica Reference FMU Feedthrough (FMI 2, tests/data/reference_fmus),
twice: A's Float64 input is bound as a parameter, A's output drives B's input through a
LinearTransformation, so the values at the end are computed by hand:

    A.Float64_continuous_output = a                      (A's bound input)
    B.Float64_continuous_output = factor * a + offset    (the connection's transformation)
    A.Float64_discrete_output   = the system-level value that reaches A.Float64_discrete_input
    B.Int32_output              = the system-level binding B.Int32_input

- libcosim (its test/data/ssp/demo and linear_transformation SSDs): version="1.0", FMUs
  beside the SSD (source="A.fmu", no type), inline ssv:ParameterSet and a referenced
  .ssv, ssc:LinearTransformation with offset before factor, the step as
  osp:FixedStepAlgorithm baseStepSize in the DefaultExperiment's annotation.
- OMSimulator 3 (its Python SSD/System/Component export): version="2.0" on the SSD and
  on every ssv:ParameterSet, FMUs under resources/, `implementation` on the components,
  connectors of kind parameter, system connectors with values in the system's inline
  ParameterBindings, a connection from a system connector written with startElement="",
  LinearTransformation attributes as str(float), a referenced resources/*.ssv, and the
  solver as oms:SimulationInformation in the system's org.openmodelica annotation.
"""
from __future__ import annotations

import zipfile
from pathlib import Path

import pytest

from icpwb.cosim.config.names import ScenarioError
from icpwb.cosim.config.scenario import parse_scenario
from icpwb.cosim.results.recorder import open_run
from icpwb.cosim.run.runner import run_scenario

FEED2 = Path(__file__).parent / "data" / "reference_fmus" / "fmi2" / "Feedthrough.fmu"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
OMS = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
A_IN, FACTOR, OFFSET, K, N = 2.0, 1.5, 0.25, 3.5, 7


def libcosim_ssp(path: Path) -> Path:
    ssd = f"""<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription name="feed-example" version="1.0"
                                xmlns:ssd="{SSD}"
                                xmlns:ssc="{SSC}"
                                xmlns:ssv="{SSV}"
                                xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations">

    <ssd:System name="cse-instance" description="Two feedthroughs">

        <ssd:Elements>
            <ssd:Component name="A" source="A.fmu">
                <ssd:ParameterBindings>
                    <ssd:ParameterBinding>
                        <ssd:ParameterValues>
                            <ssv:ParameterSet version="1.0" name="initialValues">
                                <ssv:Parameters>
                                    <ssv:Parameter name="Float64_continuous_input">
                                        <ssv:Real value="{A_IN:g}" />
                                    </ssv:Parameter>
                                </ssv:Parameters>
                            </ssv:ParameterSet>
                        </ssd:ParameterValues>
                    </ssd:ParameterBinding>
                    <ssd:ParameterBinding source="initial_values.ssv"/>
                </ssd:ParameterBindings>
            </ssd:Component>
            <ssd:Component name="B" source="B.fmu">
                <ssd:ParameterBindings>
                    <ssd:ParameterBinding>
                        <ssd:ParameterValues>
                            <ssv:ParameterSet version="1.0" name="initialValues">
                                <ssv:Parameters>
                                    <ssv:Parameter name="Int32_input">
                                        <ssv:Integer value="{N}" />
                                    </ssv:Parameter>
                                </ssv:Parameters>
                            </ssv:ParameterSet>
                        </ssd:ParameterValues>
                    </ssd:ParameterBinding>
                </ssd:ParameterBindings>
            </ssd:Component>
        </ssd:Elements>

        <ssd:Connections>
            <ssd:Connection startElement="A" startConnector="Float64_continuous_output" endElement="B" endConnector="Float64_continuous_input">
                <ssc:LinearTransformation offset="{OFFSET:g}" factor="{FACTOR:g}"/>
            </ssd:Connection>
        </ssd:Connections>

    </ssd:System>

    <ssd:DefaultExperiment startTime="0.0" stopTime="1.0">
        <ssd:Annotations>
            <ssc:Annotation type="com.opensimulationplatform">
                <osp:Algorithm>
                   <osp:FixedStepAlgorithm baseStepSize="0.1"/>
                </osp:Algorithm>
            </ssc:Annotation>
        </ssd:Annotations>
    </ssd:DefaultExperiment>

</ssd:SystemStructureDescription>
"""
    ssv = f"""<?xml version="1.0" encoding="UTF-8"?>
<ssv:ParameterSet version="1.0" name="initialValues"
        xmlns:ssv="{SSV}">
    <ssv:Parameters>
        <ssv:Parameter name="Float64_discrete_input">
            <ssv:Real value="{K:g}" />
        </ssv:Parameter>
    </ssv:Parameters>
</ssv:ParameterSet>
"""
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("SystemStructure.ssd", ssd)
        z.writestr("initial_values.ssv", ssv)
        z.write(FEED2, "A.fmu")
        z.write(FEED2, "B.fmu")
    return path


def omsimulator3_ssp(path: Path, b_implementation: str = "CoSimulation") -> Path:
    def connectors(*rows):
        return "".join(f'          <ssd:Connector name="{n}" kind="{k}">\n            <ssc:Real />\n'
                       f'          </ssd:Connector>\n' for n, k in rows)

    ssd = f"""<?xml version='1.0' encoding='utf-8'?>
<ssd:SystemStructureDescription xmlns:ssc="{SSC}" xmlns:ssd="{SSD}" xmlns:ssv="{SSV}" xmlns:ssm="http://ssp-standard.org/SSP1/SystemStructureParameterMapping" xmlns:ssb="http://ssp-standard.org/SSP1/SystemStructureSignalDictionary" xmlns:oms="{OMS}" name="default" version="2.0" generationTool="OMSimulator v3.0.0" generationDateAndTime="2026-12-19T22:00:00.000000">
  <ssd:System name="root">
    <ssd:Connectors>
{connectors(("k", "parameter"), ("u", "input"))}    </ssd:Connectors>
    <ssd:ParameterBindings>
      <ssd:ParameterBinding>
        <ssd:ParameterValues>
          <ssv:ParameterSet version="2.0" name="parameters">
            <ssv:Parameters>
              <ssv:Parameter name="k">
                <ssv:Real value="{K!r}" />
              </ssv:Parameter>
              <ssv:Parameter name="u">
                <ssv:Real value="300.0" />
              </ssv:Parameter>
              <ssv:Parameter name="B.Int32_input">
                <ssv:Integer value="{N}" />
              </ssv:Parameter>
            </ssv:Parameters>
          </ssv:ParameterSet>
        </ssd:ParameterValues>
      </ssd:ParameterBinding>
    </ssd:ParameterBindings>
    <ssd:Elements>
      <ssd:Component name="A" type="application/x-fmu-sharedlibrary" source="resources/Feedthrough.fmu" implementation="CoSimulation">
        <ssd:Connectors>
{connectors(("Float64_continuous_output", "output"), ("Float64_discrete_input", "input"), ("Float64_fixed_parameter", "parameter"))}        </ssd:Connectors>
        <ssd:ParameterBindings>
          <ssd:ParameterBinding source="resources/A.ssv" />
        </ssd:ParameterBindings>
      </ssd:Component>
      <ssd:Component name="B" type="application/x-fmu-sharedlibrary" source="resources/Feedthrough.fmu" implementation="{b_implementation}">
        <ssd:Connectors>
{connectors(("Float64_continuous_input", "input"), ("Float64_continuous_output", "output"))}        </ssd:Connectors>
      </ssd:Component>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="A" startConnector="Float64_continuous_output" endElement="B" endConnector="Float64_continuous_input">
        <ssc:LinearTransformation factor="{FACTOR!r}" offset="{OFFSET!r}" />
      </ssd:Connection>
      <ssd:Connection startElement="" startConnector="k" endElement="A" endConnector="Float64_discrete_input" />
    </ssd:Connections>
    <ssd:Annotations>
      <ssc:Annotation type="org.openmodelica">
        <oms:Annotations>
          <oms:SimulationInformation name="solver1" method="euler" stepSize="0.1" tolerance="1e-06" />
        </oms:Annotations>
      </ssc:Annotation>
    </ssd:Annotations>
  </ssd:System>
  <ssd:DefaultExperiment startTime="0.0" stopTime="1.0" />
</ssd:SystemStructureDescription>
"""
    ssv = f"""<?xml version='1.0' encoding='utf-8'?>
<ssv:ParameterSet xmlns:ssc="{SSC}" xmlns:ssv="{SSV}" version="2.0" name="parameters">
  <ssv:Parameters>
    <ssv:Parameter name="Float64_continuous_input">
      <ssv:Float64 value="{A_IN!r}" />
    </ssv:Parameter>
    <ssv:Parameter name="Float64_fixed_parameter">
      <ssv:Real value="5.0" unit="m" />
    </ssv:Parameter>
  </ssv:Parameters>
</ssv:ParameterSet>
"""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", ssd)
        z.writestr("resources/A.ssv", ssv)
        z.write(FEED2, "resources/Feedthrough.fmu")
    return path


def run(ssp: Path, tmp_path: Path, name: str, **plant) -> tuple[dict, dict]:
    raw = {"name": name, "duration": 1.0, "plant": {"ssp": str(ssp), **plant}}
    loaded = parse_scenario(raw, f"{name}.yaml", tmp_path)
    s = run_scenario(loaded, tmp_path)
    assert s["status"] == "complete"
    with open_run(s["run_file"]) as f:
        last = {k: f["traces"][k][-1] for k in f["traces"]}
    return loaded.scenario.plant, last


def check_values(last: dict) -> None:
    assert last["A.Float64_continuous_output"] == A_IN
    assert last["B.Float64_continuous_output"] == FACTOR * A_IN + OFFSET == 3.25
    assert last["A.Float64_discrete_output"] == K
    assert last["B.Int32_output"] == N


def test_a_libcosim_ssp_runs_with_its_bindings_transformation_and_step(tmp_path):
    plant, last = run(libcosim_ssp(tmp_path / "demo.ssp"), tmp_path, "libcosim")
    assert plant.communication_step == 0.1  # osp:FixedStepAlgorithm baseStepSize
    assert plant.fmus["A"].parameters == {"Float64_continuous_input": A_IN, "Float64_discrete_input": K}
    link = plant.link_specs[0]
    assert (link.src, link.dst, link.factor, link.offset) == (
        "A.Float64_continuous_output", "B.Float64_continuous_input", FACTOR, OFFSET)
    check_values(last)
    assert last["time"] == pytest.approx(1.0)


@pytest.mark.parametrize("b_impl, interface", [("CoSimulation", "cs"), ("ModelExchange", "me")])
def test_an_omsimulator3_ssp_version_2_runs_with_system_parameters(tmp_path, b_impl, interface):
    plant, last = run(omsimulator3_ssp(tmp_path / "oms.ssp", b_impl), tmp_path, f"oms_{interface}")
    assert plant.communication_step == 0.1  # oms:SimulationInformation stepSize
    assert plant.fmus["A"].interface == "cs" and plant.fmus["B"].interface == interface
    # the system parameter k reaches A through its connection; the .ssv's Float64 and Real
    assert plant.fmus["A"].parameters == {"Float64_continuous_input": A_IN, "Float64_fixed_parameter": 5.0,
                                          "Float64_discrete_input": K}
    assert plant.fmus["B"].parameters == {"Int32_input": N}
    check_values(last)


def test_the_scenario_overrides_what_the_ssp_gives(tmp_path):
    plant, last = run(omsimulator3_ssp(tmp_path / "oms.ssp"), tmp_path, "over", communication_step=0.05,
                      fmus={"A": {"parameters": {"Float64_continuous_input": 4.0}}})
    assert plant.communication_step == 0.05
    assert last["B.Float64_continuous_output"] == FACTOR * 4.0 + OFFSET


def edited(src: Path, dst: Path, old: str, new: str, member: str = "SystemStructure.ssd") -> Path:
    with zipfile.ZipFile(src) as a, zipfile.ZipFile(dst, "w") as b:
        for item in a.infolist():
            data = a.read(item.filename)
            if item.filename == member:
                assert old.encode() in data
                data = data.replace(old.encode(), new.encode())
            b.writestr(item, data)
    return dst


@pytest.mark.parametrize("member, old, new, message", [
    ("SystemStructure.ssd", 'version="2.0" generationTool', 'version="3.0" generationTool',
     "bad.ssp: SystemStructure.ssd version '3.0' is not supported (1.x or 2.0)"),
    ("SystemStructure.ssd", '<ssv:Parameter name="B.Int32_input">', '<ssv:Parameter name="C.Int32_input">',
     "bad.ssp: system parameter 'C.Int32_input' names no component variable and no connector of the system"),
    ("SystemStructure.ssd", '<ssv:Integer value="7" />', '<ssv:Integer value="7.5" />',
     "bad.ssp: parameter 'B.Int32_input': '7.5' is not a valid Integer"),
    ("SystemStructure.ssd", 'startElement="" startConnector="k"', 'startElement="" startConnector="v"',
     "bad.ssp: connection (system).v -> A.Float64_discrete_input: connections to the system's own "
     "connectors are not supported"),
    ("SystemStructure.ssd", 'implementation="CoSimulation">', 'implementation="ScheduledExecution">',
     "bad.ssp: component 'A': implementation 'ScheduledExecution' is not supported"),
    ("resources/A.ssv", '<ssv:Float64 value="2.0" />', '<ssv:Binary value="00" />',
     "bad.ssp: parameter 'Float64_continuous_input': Binary values are not supported"),
    ("SystemStructure.ssd", '<ssd:ParameterBinding source="resources/A.ssv" />',
     '<ssd:ParameterBinding source="resources/missing.ssv" />',
     "bad.ssp: parameter values resources/missing.ssv is not in the archive"),
])
def test_what_the_reader_cannot_take_is_refused_in_one_line(tmp_path, member, old, new, message):
    bad = edited(omsimulator3_ssp(tmp_path / "oms.ssp"), tmp_path / "bad.ssp", old, new, member)
    with pytest.raises(ScenarioError) as info:
        parse_scenario({"name": "bad", "duration": 1.0, "plant": {"ssp": str(bad)}}, "bad.yaml", tmp_path)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith("bad.yaml: plant.ssp: ") and message in msg


def test_an_ssp_1_0_document_is_still_schema_validated(tmp_path):
    bad = edited(libcosim_ssp(tmp_path / "demo.ssp"), tmp_path / "bad.ssp", '<ssd:Elements>',
                 '<ssd:Elements><ssd:Bogus/>')
    with pytest.raises(ScenarioError, match=r"bad\.ssp: invalid SystemStructure\.ssd \(Failed to validate"):
        parse_scenario({"name": "bad", "duration": 1.0, "plant": {"ssp": str(bad)}}, "bad.yaml", tmp_path)
