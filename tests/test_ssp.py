"""SSP: a plant read from an .ssp (fmpy.ssp's reader), and `icpwb export-ssp` writing one
that fmpy's own simulate_ssp runs with the master's results."""
from __future__ import annotations

import copy
import zipfile

import numpy as np
import pytest
from fmpy.ssp.simulation import simulate_ssp
from fmpy.ssp.ssd import Parameter, ParameterSet, read_ssd

import c_fmus
from icpwb.cosim.cli import main
from icpwb.cosim.results.recorder import open_run
from icpwb.cosim.run.runner import run_scenario
from icpwb.cosim.config.scenario import SCENARIO_DIR, ScenarioError, load_scenario, parse_scenario
from icpwb.cosim.config.ssp import export_ssp

DURATION = 3.0


def plant_only(duration=DURATION, name="plant_only"):
    raw = copy.deepcopy(load_scenario(SCENARIO_DIR / "plant_only.yaml").raw)
    raw["duration"], raw["name"] = duration, name
    return raw


def traces(summary) -> dict:
    with open_run(summary["run_file"]) as f:
        return {k: f["traces"][k][:] for k in f["traces"]}


def parameter_set(ssp) -> ParameterSet:
    """fmpy's simulate_ssp does not apply the SSD's parameter bindings itself: it takes a
    parameter set with names prefixed by the component."""
    ps = ParameterSet(name="bindings")
    for comp in read_ssd(str(ssp)).system.elements:
        for binding in comp.parameterBindings:
            for values in binding.parameterValues:
                for p in values.parameters:
                    q = Parameter(name=f"{comp.name}.{p.name}")
                    q.type, q.value = p.type, p.value
                    ps.parameters.append(q)
    return ps


def test_export_ssp_runs_in_fmpys_simulate_ssp_with_the_masters_results(fmu_dir, tmp_path, capsys):
    scenario = tmp_path / "plant_only.yaml"
    import yaml

    scenario.write_text(yaml.safe_dump(plant_only() | {"output": {"dir": str(tmp_path / "runs")}}))
    assert main(["export-ssp", str(scenario), "--out", str(tmp_path / "plant.ssp")]) == 0
    ssp = tmp_path / "plant.ssp"
    assert capsys.readouterr().out.strip() == str(ssp)
    with zipfile.ZipFile(ssp) as z:
        assert sorted(z.namelist()) == ["SystemStructure.ssd", "resources/Balloon.fmu", "resources/Phantom.fmu"]
        assert z.read("resources/Phantom.fmu") == (fmu_dir / "Phantom.fmu").read_bytes()
    ssd = read_ssd(str(ssp))  # validates against the SSP 1.0 schema
    assert [c.name for c in ssd.system.elements] == ["Balloon", "Phantom"]
    assert {u.name for u in ssd.units} == {"mmHg", "ml"}
    r = simulate_ssp(str(ssp), stop_time=DURATION, step_size=0.001, parameter_set=parameter_set(ssp))
    s = run_scenario(parse_scenario(plant_only(), "p.yaml", SCENARIO_DIR), tmp_path)
    tr = traces(s)
    # simulate_ssp labels a row with the time its step started: row i is the master's i + 1;
    # it adds up its time, so it may take one step more
    n = int(round(DURATION / 0.001))
    assert len(r) in (n, n + 1)
    r = r[:n]
    np.testing.assert_allclose(r["time"], tr["time"][:n], atol=1e-9)
    icp, vol = r["Phantom.icp"], r["Balloon.volume"]
    # fmpy starts every connector at 0 (the balloon sees 0 mmHg in its first step) and
    # couples Jacobi-style: a 1 ms transient at the start, then the same plant
    settled = slice(100, None)
    assert np.max(np.abs(icp[settled] - tr["Phantom.icp"][1:n + 1][settled])) < 5e-5
    assert np.max(np.abs(vol[settled] - tr["Balloon.volume"][1:n + 1][settled])) < 1e-7
    assert abs(icp.mean() - tr["Phantom.icp"][1:n + 1].mean()) < 1e-4


def test_a_plant_read_from_ssp_runs_bit_identical_to_its_scenario(fmu_dir, tmp_path):
    original = parse_scenario(plant_only(), "p.yaml", SCENARIO_DIR)
    ssp = export_ssp(original, tmp_path / "plant.ssp")
    raw = plant_only(name="from_ssp")
    raw["plant"] = {"ssp": str(ssp), "noise": {"Phantom.icp": 0.0}}
    loaded = parse_scenario(raw, "from_ssp.yaml", tmp_path)
    plant = loaded.scenario.plant
    assert list(plant.fmus) == ["Balloon", "Phantom"]
    assert plant.fmus["Phantom"].parameters == {"heart_rate": 60.0}
    assert plant.fmus["Balloon"].parameters == {"position": 0.63}  # a constant input, as a start value
    assert plant.links == original.scenario.plant.links
    assert "ssp:" in loaded.text  # the run file keeps the scenario as written
    a, b = traces(run_scenario(original, tmp_path)), traces(run_scenario(loaded, tmp_path))
    assert set(a) == set(b)
    for k in a:
        assert np.array_equal(a[k], b[k]), k


def test_ssp_transformations_parameters_and_overrides(fmu_dir, tmp_path):
    """A hand-edited SSD: a LinearTransformation on a connection and a scenario that
    overrides one parameter of the SSP."""
    ssp = export_ssp(parse_scenario(plant_only(), "p.yaml", SCENARIO_DIR), tmp_path / "plant.ssp")
    edited = tmp_path / "edited.ssp"
    with zipfile.ZipFile(ssp) as src, zipfile.ZipFile(edited, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "SystemStructure.ssd":
                data = data.replace(
                    b'endElement="Phantom" endConnector="balloon_volume"/>',
                    b'endElement="Phantom" endConnector="balloon_volume"><ssc:LinearTransformation '
                    b'factor="1.0" offset="0.5"/></ssd:Connection>')
            dst.writestr(item, data)
    raw = plant_only(2.0, "edited")
    raw["plant"] = {"ssp": str(edited), "fmus": {"Phantom": {"parameters": {"heart_rate": 90}}}}
    loaded = parse_scenario(raw, "e.yaml", tmp_path)
    spec = loaded.scenario.plant
    assert spec.fmus["Phantom"].parameters == {"heart_rate": 90}
    assert spec.fmus["Phantom"].path.endswith("Phantom.fmu")
    link = [k for k in spec.link_specs if k.dst == "Phantom.balloon_volume"][0]
    assert (link.factor, link.offset) == (1.0, 0.5)
    s = run_scenario(loaded, tmp_path)
    base = run_scenario(parse_scenario(plant_only(2.0, "base"), "b.yaml", SCENARIO_DIR), tmp_path)
    # the phantom sees 0.5 ml more: exp(0.11 / ml * 0.5 ml) = 5.6 % more pressure
    assert s["icp"]["mean_mmHg"] / base["icp"]["mean_mmHg"] == pytest.approx(np.exp(0.055), rel=2e-3)


def test_unsupported_ssp_content_is_refused_in_one_line(fmu_dir, tmp_path):
    ssp = export_ssp(parse_scenario(plant_only(), "p.yaml", SCENARIO_DIR), tmp_path / "plant.ssp")
    bad = tmp_path / "outside.ssp"
    with zipfile.ZipFile(ssp) as src, zipfile.ZipFile(bad, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "SystemStructure.ssd":
                data = data.replace(b'<ssd:Connection startElement="Phantom" startConnector="icp" ',
                                    b'<ssd:Connection startConnector="icp" ')
                data = data.replace(b'<ssd:Elements>', b'<ssd:Connectors><ssd:Connector name="icp" kind="input">'
                                    b'<ssc:Real/></ssd:Connector></ssd:Connectors><ssd:Elements>')
            dst.writestr(item, data)
    raw = plant_only(name="bad")
    raw["plant"] = {"ssp": str(bad)}
    with pytest.raises(ScenarioError, match=r"^bad\.yaml: plant\.ssp: outside\.ssp: connection \(system\)\.icp "
                                            r"-> Balloon\.icp: connections to the system's own connectors "
                                            r"are not supported$"):
        parse_scenario(raw, "bad.yaml", tmp_path)
    raw["plant"] = {"ssp": "nowhere.ssp"}
    with pytest.raises(ScenarioError, match=r"plant\.ssp: .*nowhere\.ssp: no such SSP file"):
        parse_scenario(raw, "bad.yaml", tmp_path)


def test_export_ssp_of_a_plant_with_typed_and_converted_connections(fmu_dir, tmp_path):
    """Connectors carry their type and unit; an SI phantom's units go into ssd:Units."""
    fmu = c_fmus.build(c_fmus.SI_PHANTOM, tmp_path, 3, ("cs",))
    raw = plant_only(1.0, "si")
    raw["roles"] = {"icp": "Brain.p_icp", "ecg": "Brain.ecg_V"}
    raw["plant"] = {"fmus": {"Balloon": {"path": "builtin:Balloon"}, "Brain": {"path": str(fmu)}},
                    "connections": ["Brain.p_icp -> Balloon.icp", "Balloon.volume -> Brain.v_balloon"],
                    "inputs": {"Balloon.position": 0.63, "Brain.heart_rate": 1.0},
                    "record": ["Brain.beats"]}
    ssp = export_ssp(parse_scenario(raw, "si.yaml", tmp_path), tmp_path / "si.ssp")
    text = zipfile.ZipFile(ssp).read("SystemStructure.ssd").decode()
    assert '<ssd:Connector name="p_icp" kind="output"><ssc:Real unit="Pa"/></ssd:Connector>' in text
    assert '<ssd:Connector name="beats" kind="output"><ssc:Integer/></ssd:Connector>' in text
    assert '<ssc:Unit name="Pa"><ssc:BaseUnit kg="1" m="-1" s="-2"/></ssc:Unit>' in text
    raw2 = plant_only(1.0, "si_back")
    raw2["roles"] = raw["roles"]
    raw2["plant"] = {"ssp": str(ssp)}
    s = run_scenario(parse_scenario(raw2, "b.yaml", tmp_path), tmp_path)
    t = run_scenario(parse_scenario(raw, "si.yaml", tmp_path), tmp_path)
    assert s["icp"]["mean_mmHg"] == t["icp"]["mean_mmHg"]  # the units are converted the same way


@pytest.mark.parametrize("solver", ["{method: rk4, step: 0.0005}", "{method: cvode, rtol: 1.0e-8, max_step: 0.01}"])
def test_export_ssp_keeps_interface_solver_and_step_and_the_round_trip_is_bit_identical(fmu_dir, tmp_path,
                                                                                        solver):
    """A Model Exchange plant exported and read back runs Model Exchange with the same
    solver and communication step: the same traces to the last bit."""
    from wbtest_scenarios import si_plant

    fmu = c_fmus.build(c_fmus.SI_PHANTOM, tmp_path, 2, ("cs", "me"))
    original = si_plant(fmu, "me_orig", f", interface: me, solver: {solver}", duration=0.5)
    plant = original.scenario.plant
    ssp = export_ssp(original, tmp_path / "me.ssp")
    read_ssd(str(ssp))  # schema-valid
    raw = copy.deepcopy(original.raw)
    raw["name"] = "me_back"
    raw["plant"] = {"ssp": str(ssp), "inputs": raw["plant"]["inputs"]}  # no step, interface or solver given
    back = parse_scenario(raw, "back.yaml", tmp_path).scenario.plant
    assert back.communication_step == plant.communication_step == 0.001
    assert back.fmus["Brain"].interface == "me" and back.fmus["Balloon"].interface == "auto"
    assert back.fmus["Brain"].solver == plant.fmus["Brain"].solver
    assert back.fmus["Brain"].solver.method == solver.split()[1].rstrip(",")
    a = traces(run_scenario(original, tmp_path))
    b = traces(run_scenario(parse_scenario(raw, "back.yaml", tmp_path), tmp_path))
    assert set(a) == set(b) and len(a["time"]) == 501
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    # the same plant through Co-Simulation differs: the round trip did not fall back to it
    cs = traces(run_scenario(si_plant(fmu, "cs", duration=0.5), tmp_path))
    assert not np.array_equal(cs["Brain.p_icp"], a["Brain.p_icp"])


def test_a_scenario_overrides_the_ssps_step_and_interface(fmu_dir, tmp_path):
    from wbtest_scenarios import si_plant

    fmu = c_fmus.build(c_fmus.SI_PHANTOM, tmp_path, 2, ("cs", "me"))
    ssp = export_ssp(si_plant(fmu, "me", ", interface: me, solver: {method: rk4}", duration=0.5),
                     tmp_path / "me.ssp")
    raw = {"name": "over", "duration": 0.5,
           "plant": {"ssp": str(ssp), "communication_step": 0.002,
                     "fmus": {"Brain": {"interface": "cs"}}}}
    plant = parse_scenario(raw, "o.yaml", tmp_path).scenario.plant
    assert plant.communication_step == 0.002 and plant.fmus["Brain"].interface == "cs"
