"""Scenario schema: what is accepted, what is refused and how the refusal reads."""
from __future__ import annotations

import copy

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from icpwb.cosim.config.plant import fmu_path
from icpwb.cosim.config.scenario import (PLANT_ONLY, SCENARIO_DIR, ScenarioError, load_scenario,
                            load_scenario_text, parse_scenario)

BASE = yaml.safe_load(PLANT_ONLY.read_text())
TRACKING = yaml.safe_load((SCENARIO_DIR / "tracking_offset_free_mpc.yaml").read_text())


def refuse(data, match: str):
    with pytest.raises(ScenarioError, match=match):
        parse_scenario(data, "s.yaml")


def with_(path: str, value):
    data = copy.deepcopy(BASE)
    node = data
    keys = path.split(".")
    for k in keys[:-1]:
        node = node.setdefault(k, {})
    node[keys[-1]] = value
    return data


def test_default_scenario_loads_into_typed_objects():
    loaded = load_scenario(PLANT_ONLY)
    sc = loaded.scenario
    assert sc.name == "plant_only" and sc.plant.communication_step == 0.001
    assert list(sc.plant.fmus) == ["Balloon", "Phantom"]
    assert sc.plant.links == [("Phantom", "icp", "Balloon", "icp"),
                              ("Balloon", "volume", "Phantom", "balloon_volume")]
    assert set(sc.limits) == {"icp"}  # the only default limit whose role is bound
    assert sc.roles["icp"] == "Phantom.icp"


def test_unknown_keys_are_refused_with_their_path():
    refuse(with_("colour", "red"), r"^s\.yaml: colour: unknown key$")
    refuse(with_("plant.fmus.Balloon.paht", "x.fmu"), r"plant\.fmus\.Balloon\.paht: unknown key")


def test_wrong_types_and_ranges_are_refused_with_their_path():
    refuse(with_("duration", "long"), r"duration: a number is expected, not the text 'long'")
    refuse(with_("duration", -1), r"duration: Input should be greater than 0")
    refuse(with_("plant.communication_step", 0), r"plant\.communication_step: .*greater than or equal to 0\.000001")
    refuse(with_("plant.noise", {"Phantom.icp": -1}), r"plant\.noise: .*must be >= 0")
    refuse(with_("seed", 1.5), r"seed: ")


def test_a_reference_that_breaks_the_position_limit_is_refused():
    def with_(path, value):
        return dict(copy.deepcopy(TRACKING), **{path: value})

    refuse(with_("reference", {"magnitude_mm": 2.5}),
           r"reference\.magnitude_mm: baseline 0\.63 \+ magnitude 2\.5 = 3\.13 mm breaks the "
           r"position limit 2\.6 mm")
    refuse(with_("reference", {"neg_magnitude_mm": 0.7}), r"reference\.neg_magnitude_mm")


def test_wiring_errors_name_the_connection():
    refuse(with_("plant.connections", ["Phantom.icp -> Nope.icp"]), r"no FMU named 'Nope'")
    refuse(with_("plant.connections", ["Phantom.icp Balloon.icp"]), r"not of the form 'A\.out -> B\.in'")
    refuse(with_("plant.connections", ["Phantom.icp -> Balloon.icp", "Phantom.ecg -> Balloon.icp"]),
           r"connected twice")
    refuse(with_("controller", {"type": "none", "period": 0.0015}), r"not a whole multiple")


def test_yaml_syntax_errors_carry_the_line():
    with pytest.raises(ScenarioError, match=r"^bad\.yaml:3: YAML syntax error"):
        load_scenario_text("name: x\nduration: 1\n\tplant: 1\n", "bad.yaml")


def test_fmu_paths_are_relative_to_the_scenario_file(tmp_path):
    (tmp_path / "sub").mkdir()
    text = PLANT_ONLY.read_text().replace("builtin:Phantom", "../my/Phantom.fmu")
    p = tmp_path / "sub" / "s.yaml"
    p.write_text(text)
    assert fmu_path(load_scenario(p), "Phantom") == (tmp_path / "sub" / "../my/Phantom.fmu")


def test_sweeps_expand_to_a_grid_of_validated_runs():
    data = with_("sweep", {"plant.fmus.Phantom.parameters.heart_rate": [60, 90],
                           "plant.fmus.Phantom.path": ["builtin:Phantom", "builtin:PhantomStiff"],
                           "seed": [1, 2, 3]})
    runs = parse_scenario(data, "s.yaml").expand()
    assert len(runs) == 12 and len({n for n, _ in runs}) == 12
    name, first = runs[0]
    assert name == "plant_only-heart_rate=60-path=Phantom-seed=1"
    assert first.scenario.plant.fmus["Phantom"].parameters["heart_rate"] == 60
    assert runs[-1][1].scenario.seed == 3
    assert runs[-1][1].scenario.plant.fmus["Phantom"].path == "builtin:PhantomStiff"


def test_a_sweep_over_a_field_that_does_not_exist_is_refused():
    data = with_("sweep", {"plant.fmus.Phantom.colour": ["red"]})
    with pytest.raises(ScenarioError, match=r"sweep .*plant\.fmus\.Phantom\.colour: unknown key"):
        parse_scenario(data, "s.yaml").expand()
    data = with_("sweep", {"duration": [1.0, -2.0]})
    with pytest.raises(ScenarioError, match=r"duration=_2\.0\): duration: Input should be greater"):
        parse_scenario(data, "s.yaml").expand()


# --- fuzzing: the loader never lets anything but a ScenarioError escape ----------------
leaf = st.one_of(st.none(), st.booleans(), st.integers(-10**20, 10**20),
                 st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12))
value = st.recursive(leaf, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                   st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                     max_leaves=12)


def _paths(node, prefix=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield prefix + (i,)
            yield from _paths(v, prefix + (i,))


PATHS = list(_paths(BASE)) + [("sweep",), ("reference",), ("learning",), ("controller", "class"),
                              ("roles",), ("roles", "icp"), ("plant", "limits")]


def _accept_or_refuse(fn, *args):
    try:
        loaded = fn(*args)
        for _, run in loaded.expand():
            assert run.scenario.duration > 0
    except ScenarioError as exc:
        assert str(exc) and "\n" not in str(exc)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(path=st.sampled_from(PATHS), new=value)
def test_fuzz_mutated_scenarios(path, new):
    data = copy.deepcopy(BASE)
    node = data
    for k in path[:-1]:
        node = node[k] if isinstance(node, dict) or isinstance(k, int) else node
    try:
        node[path[-1]] = new
    except (TypeError, IndexError, KeyError):
        return
    _accept_or_refuse(parse_scenario, data, "fuzz.yaml")


@settings(max_examples=300, deadline=None)
@given(text=st.text(max_size=200))
def test_fuzz_arbitrary_text(text):
    _accept_or_refuse(load_scenario_text, text, "fuzz.yaml")


@settings(max_examples=200, deadline=None)
@given(data=value)
def test_fuzz_arbitrary_documents(data):
    _accept_or_refuse(load_scenario_text, yaml.safe_dump(data), "fuzz.yaml")


# --- strict values -----------------------------------------------------------------------
def test_duplicated_yaml_keys_are_refused_with_the_line():
    with pytest.raises(ScenarioError, match=r"^d\.yaml:3: YAML syntax error: duplicated key 'duration'"):
        load_scenario_text("name: x\nduration: 1\nduration: 2\n", "d.yaml")


def test_booleans_are_not_numbers_and_values_must_be_finite():
    refuse(with_("duration", True), r"duration: .*not a boolean")
    refuse(with_("plant.noise", {"Phantom.icp": float("inf")}), r"plant\.noise\.Phantom\.icp: .*finite")
    refuse(with_("plant.limits", {"icp": {"max": float("nan")}}), r"plant\.limits\.icp\.max: .*finite")
    refuse(with_("plant.fmus.Phantom.parameters", {"heart_rate": float("nan")}), r"heart_rate")


def test_unsafe_names_and_empty_sweeps_are_refused():
    refuse(with_("name", ".."), r"^s\.yaml: name: .*not a usable folder name")
    refuse(with_("name", "a/b"), r"^s\.yaml: name: ")
    data = with_("plant.fmus", {"Bal.loon": {"path": "x.fmu"}})
    refuse(data, r"FMU name 'Bal\.loon' must be an identifier")
    refuse(with_("sweep", {"seed": []}), r"sweep\.seed: .*at least 1 item")


def test_dotted_parameter_names_can_be_swept_and_long_names_do_not_collide():
    data = with_("sweep", {"plant.fmus.Phantom.parameters.solver.tolerance": [1e-6, 1e-7]})
    runs = parse_scenario(data, "s.yaml").expand()
    params = [r.scenario.plant.fmus["Phantom"].parameters for _, r in runs]
    assert params[0]["solver.tolerance"] == 1e-6 and params[1]["solver.tolerance"] == 1e-7
    data = with_("name", "n" * 70)
    data["sweep"] = {"plant.fmus.Phantom.parameters.heart_rate": [60.123456, 60.123457]}
    names = [n for n, _ in parse_scenario(data, "s.yaml").expand()]
    assert len(set(names)) == 2 and all(len(n) <= 80 for n in names)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(path=st.sampled_from(list(_paths(TRACKING))), new=value)
def test_fuzz_values_of_a_plugin_scenario(path, new):
    """Values (not only structure) of a scenario with controller and reference plug-ins."""
    data = copy.deepcopy(TRACKING)
    node = data
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = new
    _accept_or_refuse(parse_scenario, data, "fuzz.yaml")


def test_a_shipped_scenario_by_name_from_any_folder(tmp_path, monkeypatch):
    """A relative path that names no file here names a shipped scenario, as the docs write
    it or without folder and suffix; a file of that name here wins; a misspelt name is
    refused in one line with the closest shipped one."""
    from icpwb.cosim.config.scenario import SCENARIO_DIR, load_scenario

    monkeypatch.chdir(tmp_path)
    for name in ("tracking_pid", "tracking_pid.yaml", "scenarios/tracking_pid.yaml"):
        loaded = load_scenario(name)
        assert loaded.scenario.name == "tracking_pid" and loaded.base_dir == SCENARIO_DIR
    assert load_scenario("bench/tracking_pid").base_dir == SCENARIO_DIR / "bench"
    (tmp_path / "tracking_pid.yaml").write_text((SCENARIO_DIR / "plant_only.yaml").read_text())
    assert load_scenario("tracking_pid.yaml").scenario.name == "plant_only"
    with pytest.raises(ScenarioError) as info:
        load_scenario("traking_pid")
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("traking_pid: cannot read the scenario")
    assert "(did you mean 'tracking_pid'?)" in msg
    with pytest.raises(ScenarioError, match="cannot read the scenario"):
        load_scenario(tmp_path / "absent.yaml")  # absolute: no shipped fallback
