"""Unit conversion through BaseUnit definitions, and a phantom in SI units swapped in.

`SIPhantom` (tests/c_fmus.py) is the workbench's phantom written in C with other names
and units: ICP `p_icp` in Pa, balloon volume input `v_balloon` in m3, ECG `ecg_V` in V,
heart rate as an input in Hz. Its UnitDefinitions give each unit's SI exponents, so the
master converts Balloon.volume (ml) -> v_balloon (m3), p_icp (Pa) -> Balloon.icp (mmHg),
and the ECG (V) to the mV the tracking controller asks for; the role channels are
recorded in their roles' units (ICP in mmHg, ECG in mV).
"""
from __future__ import annotations

import copy
import json
import textwrap

import numpy as np
import pytest

import c_fmus
from icpwb.cosim.fmi.fmu import FMUError
from icpwb.cosim.step.master import Master
from icpwb.cosim.results.recorder import open_run
from icpwb.cosim.run.runner import run_scenario
from icpwb.cosim.config.scenario import SCENARIO_DIR, load_scenario, load_scenario_text, parse_scenario
from icpwb.cosim.fmi.units import Conversion, UnitDef, UnitMismatch, known, resolve


@pytest.fixture(scope="module")
def si(tmp_path_factory):
    work = tmp_path_factory.mktemp("si")
    out = {fmi: c_fmus.build(c_fmus.SI_PHANTOM, work, fmi, ("cs", "me")) for fmi in (2, 3)}
    # the same FMU with the Pa unit's definition removed, and with p_icp said to be 'mmHg'
    # without a definition (a unit that only matches by name)
    out["no_pa"] = c_fmus.build(c_fmus.SI_PHANTOM, work, 2, ("cs",), name="NoPa", xml_edit=lambda x: x.replace(
        '<Unit name="Pa"><BaseUnit kg="1" m="-1" s="-2"/></Unit>', '<Unit name="Pa"/>'))
    out["by_name"] = c_fmus.build(c_fmus.SI_PHANTOM, work, 2, ("cs",), name="ByName", xml_edit=lambda x: x.replace(
        '<Unit name="Pa"><BaseUnit kg="1" m="-1" s="-2"/></Unit>',
        '<Unit name="Pa"><BaseUnit kg="1" m="-1" s="-2"/></Unit><Unit name="mmHg"/>').replace(
        '<Real unit="Pa"/>', '<Real unit="mmHg"/>'))  # p_icp, the one Pa output
    return out


def plant_text(fmu, name="si_plant", connections=None, extra="", roles=None, duration=5.0):
    connections = connections or ["Brain.p_icp -> Balloon.icp", "Balloon.volume -> Brain.v_balloon"]
    roles = roles or "{icp: Brain.p_icp, ecg: Brain.ecg_V, balloon_volume: Balloon.volume}"
    return textwrap.dedent(f"""\
        name: {name}
        duration: {duration}
        seed: 1
        roles: {roles}
        plant:
          communication_step: 0.001
          fmus:
            Balloon: {{path: builtin:Balloon}}
            Brain: {{path: {fmu}{extra}}}
          connections: [{', '.join(connections)}]
          inputs: {{Balloon.position: 0.63, Brain.heart_rate: 1.0}}
        """)


# ----------------------------------------------------------------------- the rules
def test_resolve_converts_by_definitions_and_refuses_other_exponents():
    pa = UnitDef("Pa", (1, -1, -2, 0, 0, 0, 0, 0))
    conv, note = resolve(pa, known("mmHg"), "x")
    assert note is None and conv.factor == pytest.approx(1 / 133.322387415, rel=1e-12) and conv.offset == 0
    degc = UnitDef("degC", (0, 0, 0, 0, 1, 0, 0, 0), 1.0, 273.15)
    kelvin = known("K")
    conv, _ = resolve(degc, kelvin, "x")
    assert conv.apply(37.0) == pytest.approx(310.15) and conv.describe() == "K = 1 * degC + 273.15"
    back, _ = resolve(kelvin, degc, "x")
    assert back.apply(310.15) == pytest.approx(37.0)
    with pytest.raises(UnitMismatch, match=r"x: unit 'V' \(kg\.m2\.s-3\.A-1\) cannot be converted to "
                                           r"'mmHg' \(kg\.m-1\.s-2\)"):
        resolve(known("V"), known("mmHg"), "x")
    with pytest.raises(UnitMismatch, match=r"unit 'bpm' cannot be converted to '1/min' \('bpm' has no "
                                           r"BaseUnit definition\)"):
        resolve(UnitDef("bpm", None), known("1/min"), "x")
    assert resolve(UnitDef("bpm", None), UnitDef("bpm", None), "x") == (None, "by name")
    assert resolve(None, known("mm"), "x") == (None, "unchecked")
    assert resolve(known("mm"), known("mm"), "x") == (None, None)
    assert resolve(known("ml"), known("cm3"), "x") == (None, None)  # same definition: no conversion
    assert isinstance(resolve(known("ml"), known("l"), "x")[0], Conversion)


# ----------------------------------------------------------------------- the plant
def test_si_phantom_gives_the_builtin_plant_in_other_units(si, fmu_dir, tmp_path):
    loaded = load_scenario_text(plant_text(si[2]), "si.yaml", tmp_path)
    m = Master(loaded)
    try:
        conv = {(c["where"], c["from"], c["to"]): c for c in m.unit_conversions}
    finally:
        m.close()
    assert conv[("connection", "Brain.p_icp", "Balloon.icp")]["factor"] == pytest.approx(1 / c_fmus.MMHG, rel=1e-12)
    assert conv[("connection", "Balloon.volume", "Brain.v_balloon")]["factor"] == pytest.approx(1e-6, rel=1e-12)
    assert conv[("record", "Brain.p_icp", "role icp")]["formula"] == "mmHg = 0.007500615758 * Pa"
    assert conv[("record", "Brain.ecg_V", "role ecg")]["factor"] == 1000.0
    assert m.interface_warnings == [] and m.unchecked_units == []
    s = run_scenario(loaded, tmp_path)
    base = copy.deepcopy(load_scenario(SCENARIO_DIR / "plant_only.yaml").raw)
    base["duration"] = 5.0
    b = run_scenario(parse_scenario(base, "plant_only.yaml", SCENARIO_DIR), tmp_path)
    with open_run(s["run_file"]) as f, open_run(b["run_file"]) as g:
        icp, ecg = f["traces/Brain.p_icp"], f["traces/Brain.ecg_V"]
        assert (icp.attrs["unit"], icp.attrs["fmu_unit"]) == ("mmHg", "Pa")
        assert (ecg.attrs["unit"], ecg.attrs["fmu_unit"], ecg.attrs["conversion"]) == ("mV", "V", "mV = 1000 * V")
        assert json.loads(f.attrs["unit_conversions"]) == m.unit_conversions
        # the same physics: within the solvers' difference (RK4 at 0.1 ms vs 1 ms)
        assert np.max(np.abs(icp[:] - g["traces/Phantom.icp"][:])) < 1e-9
        assert np.max(np.abs(ecg[:] - g["traces/Phantom.ecg"][:])) < 1e-9
        assert np.max(np.abs(f["traces/Balloon.volume"][:] - g["traces/Balloon.volume"][:])) < 1e-12
        assert f["traces/Brain.beats"][-1] == 5  # R peaks at 0.3 + k s
    assert s["icp"]["mean_mmHg"] == pytest.approx(b["icp"]["mean_mmHg"], abs=1e-9)
    assert s["icp"]["beat_p2p_mmHg"] == pytest.approx(b["icp"]["beat_p2p_mmHg"], abs=1e-9)
    assert s["icp"]["beats"] == b["icp"]["beats"] == 4
    assert "warnings" not in s


def test_units_with_other_exponents_are_refused_naming_both(si, tmp_path):
    loaded = load_scenario_text(plant_text(si[2], connections=["Brain.ecg_V -> Balloon.icp",
                                                               "Balloon.volume -> Brain.v_balloon"]),
                                "bad.yaml", tmp_path)
    with pytest.raises(FMUError, match=r"^Balloon \(Balloon\.fmu\): variable 'icp' has unit 'mmHg', but "
                                       r"Brain\.ecg_V delivers 'V' \(unit 'V' \(kg\.m2\.s-3\.A-1\) cannot be "
                                       r"converted to 'mmHg' \(kg\.m-1\.s-2\)\)$"):
        Master(loaded)


def test_a_unit_without_definition_is_not_converted(si, tmp_path):
    loaded = load_scenario_text(plant_text(si["no_pa"]), "nopa.yaml", tmp_path)
    with pytest.raises(FMUError, match=r"variable 'icp' has unit 'mmHg', but Brain\.p_icp delivers 'Pa' "
                                       r"\(unit 'Pa' cannot be converted to 'mmHg' \('Pa' has no BaseUnit "
                                       r"definition\)\)"):
        Master(loaded)


def test_an_undefined_unit_matches_only_by_name_with_a_warning(si, tmp_path):
    loaded = load_scenario_text(plant_text(si["by_name"], duration=0.1), "byname.yaml", tmp_path)
    m = Master(loaded)
    m.close()
    assert m.interface_warnings == ["units match by name only ('mmHg' has no BaseUnit definition): "
                                    "Brain.p_icp -> Balloon.icp"]
    assert [c["to"] for c in m.unit_conversions] == ["Brain.v_balloon", "role ecg"]


def test_a_role_channel_that_cannot_be_reported_in_the_roles_unit_is_refused(si, tmp_path):
    roles = "{icp: Brain.ecg_V, balloon_volume: Balloon.volume}"
    with pytest.raises(FMUError, match=r"roles\.icp: Brain\.ecg_V has unit 'V', which cannot be reported "
                                       r"in the role's unit 'mmHg'"):
        Master(load_scenario_text(plant_text(si[2], roles=roles), "r.yaml", tmp_path))


def test_a_connection_transformation_applies_before_the_unit_conversion(si, fmu_dir, tmp_path):
    """{factor: 0}: the phantom sees no balloon; {offset: 0.5}: 0.5 ml more (in the source's
    unit, ml, converted to m3 after)."""
    conns = ["Brain.p_icp -> Balloon.icp", "{from: Balloon.volume, to: Brain.v_balloon, factor: 0.0}"]
    s = run_scenario(load_scenario_text(plant_text(si[2], "cut", conns, duration=2.0), "c.yaml", tmp_path),
                     tmp_path)
    conns = ["Brain.p_icp -> Balloon.icp", "{from: Balloon.volume, to: Brain.v_balloon, factor: 1.0, "
             "offset: 0.5}"]
    t = run_scenario(load_scenario_text(plant_text(si[2], "shift", conns, duration=2.0), "s.yaml", tmp_path),
                     tmp_path)
    # v_balloon = 0 m3 in the first, (volume + 0.5 ml) in the second: exp(E * 0.5 ml) higher
    assert t["icp"]["mean_mmHg"] > s["icp"]["mean_mmHg"] * np.exp(0.11 * 0.5) * 0.99


# ----------------------------------------------------------------------- the acceptance case
def swapped(fmu, name: str, extra: dict | None = None):
    """tracking_offset_free_mpc with the built-in phantom replaced through roles and
    connections only (and the ECG noise moved to the new channel)."""
    base = load_scenario(SCENARIO_DIR / "tracking_offset_free_mpc.yaml")
    raw = copy.deepcopy(base.raw)
    plant = raw["plant"]
    plant["fmus"] = {"Motor": plant["fmus"]["Motor"], "Balloon": plant["fmus"]["Balloon"],
                     "Brain": {"path": str(fmu), **(extra or {})}}
    plant["connections"] = [c for c in plant["connections"] if "Phantom" not in c] + [
        "Brain.p_icp -> Balloon.icp", "Balloon.volume -> Brain.v_balloon"]
    plant["inputs"] = {"Brain.heart_rate": 1.0}  # Hz: 60 BPM
    plant["noise"] = {"Motor.position": plant["noise"]["Motor.position"], "Brain.ecg_V": plant["noise"]["Phantom.ecg"]}
    raw["roles"] |= {"icp": "Brain.p_icp", "ecg": "Brain.ecg_V"}
    raw["name"] = name
    return base, parse_scenario(raw, f"{name}.yaml", base.base_dir)


def triggers(run_file) -> np.ndarray:
    with open_run(run_file) as f:
        t, trig = f["controller/time"][:], f["controller/trigger"][:]
    return t[trig > 0.5]


@pytest.mark.parametrize("fmi, extra", [(2, None), (3, None), (2, {"interface": "me"})])
def test_si_phantom_swapped_into_offset_free_tracking(si, fmu_dir, tmp_path, fmi, extra):
    base, loaded = swapped(si[fmi], f"si_tracking_{fmi}{'me' if extra else 'cs'}", extra)
    s = run_scenario(loaded, tmp_path)
    b = run_scenario(base, tmp_path)
    assert s["status"] == b["status"] == "complete"
    # the controller gets the ECG in mV (converted from V) and the QRS trigger fires on
    # every beat after its 2 s learning phase: R peaks at 0.3 + k s, detected 20-50 ms later
    trig = triggers(s["run_file"])
    peaks = 0.3 + np.arange(2, 30)
    assert trig.shape == peaks.shape, trig
    assert np.all((trig - peaks > 0.015) & (trig - peaks < 0.05)), trig - peaks
    assert np.array_equal(trig, triggers(b["run_file"]))
    assert s["controller"]["beats"] == b["controller"]["beats"] == 28
    # ICP is reported in mmHg through the role, whatever the FMU's unit
    assert s["icp"]["channel"] == "Brain.p_icp"
    assert s["icp"]["mean_mmHg"] == pytest.approx(b["icp"]["mean_mmHg"], abs=0.01)
    assert 14.5 < s["icp"]["mean_mmHg"] < 16.0
    with open_run(s["run_file"]) as f:
        assert f["traces/Brain.p_icp"].attrs["unit"] == "mmHg"
        assert f["controller/measured.Brain.ecg_V"].attrs["unit"] == "mV"
        ecg = f["controller/measured.Brain.ecg_V"][:]
        assert 0.9 < ecg.max() < 1.2  # R waves of 1 mV (plus 0.02 mV noise)
    # tracking as good as with the built-in phantom
    assert abs(s["tracking"]["nrmse_pct"] - b["tracking"]["nrmse_pct"]) < 1e-6  # as the README says
    assert s["constraint_violations"] == b["constraint_violations"]
