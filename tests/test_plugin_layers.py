"""The plug-in layers: cosim knows controllers, learners and the plant's meaning only
through protocols, registries and roles."""
from __future__ import annotations

import ast
import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from cosim import plugins
from cosim.bus import CONSTANT, CONTROLLER, layout
from cosim.scenario import SCENARIO_DIR, ScenarioError, parse_scenario

ROOT = Path(__file__).resolve().parents[1]
TRACKING = yaml.safe_load((SCENARIO_DIR / "tracking_offset_free_mpc.yaml").read_text())


def test_no_cosim_module_imports_control_or_learning():
    offenders = []
    for path in sorted((ROOT / "cosim").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            offenders += [f"{path.name}:{node.lineno} {n}" for n in names
                          if n.split(".")[0] in ("control", "learning")]
    assert offenders == []


def test_the_projects_own_plugins_are_registered_through_entry_points():
    assert {"pid", "mpc", "offset_free_mpc"} <= set(plugins.available(plugins.CONTROLLERS))
    assert "gp_ucb" in plugins.available(plugins.LEARNERS)
    with pytest.raises(plugins.PluginError, match=r"no controller named 'nope' \(known: .*mpc"):
        plugins.load(plugins.CONTROLLERS, "nope")


def test_bus_layout_is_computed_from_names_alone():
    driven = {"B.position": "A.position", "A.load": "B.force", "B.level": CONSTANT,
              "A.current": CONTROLLER}
    bus = layout(["A", "B"], driven, ["B.level"], ["A.current"],
                 needed=["A.position", "B.force", "A.position", "B.icp", "A.current"])
    assert bus.slots == ["A.position", "B.force", "B.icp", "B.level", "A.current"]
    assert bus.n_outputs == 3
    a, b = bus.units
    assert (a.outputs, a.offset, a.inputs) == (["position"], 0, ["load", "current"])
    assert a.in_index.tolist() == [1, 4]  # load <- B.force, current <- its actuator slot
    assert (b.outputs, b.offset, b.inputs) == (["force", "icp"], 1, ["position", "level"])
    assert b.in_index.tolist() == [0, 3]
    assert bus.indices(["B.icp", "A.position"]).tolist() == [2, 0]


def _tracking(**changes) -> dict:
    data = copy.deepcopy(TRACKING)
    for key, value in changes.items():
        data[key] = value
    return data


def test_default_limits_attach_to_bound_roles_and_can_be_removed():
    sc = parse_scenario(_tracking(), "t.yaml").scenario
    assert {k: (v.channel, v.min, v.max) for k, v in sc.limits.items()} == {
        "position": ("Motor.position", 0.0, 2.6), "velocity": ("Motor.velocity", -100.0, 100.0),
        "current": ("Motor.current", -10.0, 10.0), "icp": ("Phantom.icp", 0.0, 40.0)}
    data = _tracking()
    data["plant"]["limits"] = {"velocity": None, "icp": {"max": 30.0}}
    sc = parse_scenario(data, "t.yaml").scenario
    assert set(sc.limits) == {"position", "current", "icp"}
    assert (sc.limits["icp"].channel, sc.limits["icp"].max) == ("Phantom.icp", 30.0)
    roles = dict(TRACKING["roles"])
    del roles["velocity"]
    assert "velocity" not in parse_scenario(_tracking(roles=roles), "t.yaml").scenario.limits


def test_roles_and_plugin_sections_are_validated_with_their_yaml_path():
    with pytest.raises(ScenarioError, match=r"^t\.yaml: roles\.icp: no FMU named 'Brain'$"):
        parse_scenario(_tracking(roles={**TRACKING["roles"], "icp": "Brain.icp"}), "t.yaml")
    data = _tracking()
    data["controller"]["options"]["horizon"] = "long"
    with pytest.raises(ScenarioError, match=r"^t\.yaml: controller\.options\.horizon: "):
        parse_scenario(data, "t.yaml")
    with pytest.raises(ScenarioError, match=r"^t\.yaml: reference\.colour: unknown key"):
        parse_scenario(_tracking(reference={"colour": 1}), "t.yaml")
    data = _tracking()
    data["controller"]["type"] = "fuzzy"
    with pytest.raises(ScenarioError, match=r"controller\.type: no controller named 'fuzzy'"):
        parse_scenario(data, "t.yaml")
    with pytest.raises(ScenarioError, match=r"learning\.learner: no learner named 'grid'"):
        parse_scenario(_tracking(learning={"learner": "grid"}), "t.yaml")
    data = _tracking(learning={})
    data["controller"]["type"] = "pid"
    with pytest.raises(ScenarioError, match=r"learning: the 'pid' controller cannot be driven"):
        parse_scenario(data, "t.yaml")


def test_a_plugin_that_needs_an_unbound_role_says_which(tmp_path, fmu_dir):
    from cosim.runner import make_controller

    roles = {k: v for k, v in TRACKING["roles"].items() if k != "ecg"}
    loaded = parse_scenario(_tracking(roles=roles), "t.yaml", SCENARIO_DIR)
    with pytest.raises(ScenarioError, match=r"needs the role 'ecg'"):
        make_controller(loaded)
