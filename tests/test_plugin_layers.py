"""The plug-in layers: cosim knows controllers, learners and the plant's meaning only
through protocols, registries and roles."""
from __future__ import annotations

import ast
import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from icpwb.cosim import plugins
from icpwb.cosim.step.bus import CONSTANT, CONTROLLER, layout
from icpwb.cosim.config.scenario import SCENARIO_DIR, ScenarioError, parse_scenario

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
    from icpwb.cosim.run.runner import make_controller

    roles = {k: v for k, v in TRACKING["roles"].items() if k != "ecg"}
    loaded = parse_scenario(_tracking(roles=roles), "t.yaml", SCENARIO_DIR)
    with pytest.raises(ScenarioError, match=r"needs the role 'ecg'"):
        make_controller(loaded)


# --- instance names are free: roles carry the meaning ------------------------------------
RENAME = {"Motor": "Drive", "Balloon": "Hydraulics", "Phantom": "Brain"}


def renamed_text(text: str) -> str:
    """The scenario with its FMU instances renamed (built-in model paths unchanged)."""
    import re

    for old, new in RENAME.items():
        text = re.sub(rf"(?<!builtin:)\b{old}\b(?=[.:])", new, text)
    return text


SHORT_LEARNING = {"iterations": 2, "random_points": 2, "periods": 1, "baseline_periods": 1,
                  "final_periods": 1, "max_settle_periods": 3}


def _run(text: str, out: Path, **changes):
    from icpwb.cosim.run.runner import run_scenario

    data = yaml.safe_load(text) | changes
    loaded = parse_scenario(data, "renamed.yaml", SCENARIO_DIR)
    return run_scenario(loaded, out)


@pytest.mark.parametrize("name,changes", [
    ("tracking_offset_free_mpc", {"duration": 4.0}),
    ("modulation_90bpm", {"duration": 60.0, "learning": SHORT_LEARNING}),
])
def test_renamed_instances_give_bit_identical_results(fmu_dir, tmp_path, name, changes):
    import sys

    sys.path.insert(0, str(ROOT / "scripts"))
    from same_traces import compare

    from icpwb.cosim.results.recorder import open_run

    text = (SCENARIO_DIR / f"{name}.yaml").read_text()
    new = renamed_text(text)
    assert "Drive.position" in new and "builtin:Motor" in new and "Motor." not in new
    a = _run(text, tmp_path / "a", **changes)
    b = _run(new, tmp_path / "b", **changes)
    assert a["status"] == b["status"] == "complete"
    with open_run(a["run_file"]) as fa, open_run(b["run_file"]) as fb:
        for group in ("traces", "controller"):
            assert compare(fa, fb, group, RENAME, ignore=("time_us",)) == []
        assert "Brain.icp" in fb["traces"] and "measured.Drive.position" in fb["controller"]
        assert json_attr(fb, "roles")["icp"] == "Brain.icp"
        if "learning" in changes:
            for col in fa["learning/iterations"]:
                assert np.array_equal(fa["learning/iterations"][col][:],
                                      fb["learning/iterations"][col][:], equal_nan=True)
    for block in ("tracking", "icp", "learning"):
        strip = lambda d: {k: v for k, v in (d or {}).items() if k != "channel"}  # noqa: E731
        assert strip(a.get(block)) == strip(b.get(block)), block
    assert b["tracking"]["channel"] == "Drive.position" and b["icp"]["channel"] == "Brain.icp"
    assert a["constraint_violations"] == b["constraint_violations"]


def json_attr(f, name):
    import json

    return json.loads(f.attrs[name])


# --- a throwaway package adds a controller and a learner through entry points -----------
PLUGIN_MODULE = '''
"""A third party's controller and learner, found by name through entry points."""
from pydantic import BaseModel, ConfigDict

from icpwb.cosim.plugins import Controller, ControllerPlugin
from icpwb.learning.plugin import EpisodicLearnerPlugin


class HoldOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")
    target_mm: float = 0.63
    kp: float = 1.0
    kd: float = 0.01


class Hold(Controller):
    """PD hold of the piston position."""

    def __init__(self, opts, position, velocity, current):
        self.opts = opts
        self.measurements, self.actuators = [position, velocity], [current]
        self.log_channels = [("target_mm", "mm")]
        self.references = {"position": "target_mm"}

    def step(self, t, y, u, log):
        u[0] = self.opts.kp * (self.opts.target_mm - y[0]) - self.opts.kd * y[1]
        log[0] = self.opts.target_mm


class HoldPlugin(ControllerPlugin):
    options_model = HoldOptions

    def build(self, options, reference, io, ctx):
        r = ctx.roles
        return Hold(options, r.require("position", "hold"), r.require("velocity", "hold"),
                    io.actuator or r.require("current", "hold"))


class Grid:
    """Deterministic corner-to-corner grid search: ask/tell like skopt."""

    def __init__(self, bounds):
        self.bounds, self.told = bounds, []

    def ask(self, context):
        k = len(self.told)
        return [lo + (hi - lo) * ((k * 0.37) % 1.0) for lo, hi in self.bounds]

    def tell(self, theta, context, J, info):
        self.told.append((list(theta), J))

    def state(self):
        return {"told": len(self.told)}


class GridPlugin(EpisodicLearnerPlugin):
    def make_learner(self, options, seed):
        return Grid([tuple(options.delay_s), tuple(options.magnitude_mm)])
'''


@pytest.fixture()
def throwaway_package(tmp_path) -> Path:
    site = tmp_path / "site"
    (site / "wbplug_demo").mkdir(parents=True)
    (site / "wbplug_demo" / "__init__.py").write_text(PLUGIN_MODULE)
    info = site / "wbplug_demo-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: wbplug-demo\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[icpwb.controllers]\nhold = wbplug_demo:HoldPlugin\n\n"
        "[icpwb.learners]\ngrid = wbplug_demo:GridPlugin\n")
    return site


def _icpwb(site: Path, *args, cwd: Path):
    import os
    import subprocess
    import sys

    env = dict(os.environ, PYTHONPATH=str(site))
    return subprocess.run([sys.executable, "-m", "icpwb.cosim.cli", *map(str, args)], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=300)


def test_a_throwaway_package_adds_a_controller_and_a_learner(fmu_dir, tmp_path, throwaway_package):
    import json

    listed = _icpwb(throwaway_package, "plugins", cwd=tmp_path)
    assert listed.returncode == 0, listed.stderr
    assert "hold" in listed.stdout and "grid" in listed.stdout
    hold = yaml.safe_load((SCENARIO_DIR / "tracking_offset_free_mpc.yaml").read_text())
    hold |= {"name": "hold", "duration": 2.0, "reference": None}
    hold["controller"] = {"type": "hold", "options": {"target_mm": 1.1}}
    del hold["reference"]
    grid = yaml.safe_load((SCENARIO_DIR / "modulation_90bpm.yaml").read_text())
    grid |= {"name": "grid", "duration": 60.0, "learning": SHORT_LEARNING | {"learner": "grid"}}
    for data in (hold, grid):
        data["controller"].setdefault("options", {})
        if "model" in data["controller"]["options"]:
            data["controller"]["options"]["model"] = str(SCENARIO_DIR / "motor_model.json")
        path = tmp_path / f"{data['name']}.yaml"
        path.write_text(yaml.safe_dump(data))
        proc = _icpwb(throwaway_package, "run", path, "--out", tmp_path / "runs", cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        printed = proc.stdout.splitlines()
    s = json.loads((tmp_path / "runs" / "hold" / "summary.json").read_text())
    assert s["status"] == "complete" and s["tracking"]["channel"] == "Motor.position"
    from icpwb.cosim.results.recorder import open_run

    with open_run(tmp_path / "runs" / "hold" / "run.h5") as f:
        final = f["traces"]["Motor.position"][-200:]
    # a PD hold against the balloon's load: it settles short of its target (no integral)
    assert 0.8 < final.mean() < 1.1 and np.ptp(final) < 0.01
    assert s["tracking"]["mate_mm"] == pytest.approx(1.1 - 0.63, abs=0.01)  # at the start
    g = json.loads((tmp_path / "runs" / "grid" / "summary.json").read_text())
    assert g["status"] == "complete" and g["learning"]["iterations"] == 2
    delays = [0.0, 0.2 * 0.37]  # the grid learner's first two points
    assert min(abs(g["learning"]["theta_best"]["delay_s"] - d) for d in delays) < 1e-12
    assert g["controller"]["learner"] == {"told": 2}  # the learner's own state, logged
    # the learner's lines come from its plug-in's hook (the episodic loop's, reused)
    tb, icp = g["learning"]["theta_best"], g["icp"]
    assert (f"  amplification {icp['amplification']:.3f} (AMP {icp['amplification_amp']:.3f}), "
            f"max mean increase {icp['max_mean_increase_pct']:.2f} % "
            f"({icp['max_mean_increase_vs_rest_pct']:.2f} % against the rest before it), after 2 iterations; best delay "
            f"{tb['delay_s']:.3f} s, magnitude {tb['magnitude_mm']:.3f} mm") in printed
    bad = hold | {"name": "bad", "controller": {"type": "hold", "options": {"gain": 1}}}
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(bad))
    proc = _icpwb(throwaway_package, "run", tmp_path / "bad.yaml", cwd=tmp_path)
    assert proc.returncode == 2  # a configuration error
    assert proc.stderr.strip() == "icpwb: error: bad.yaml: controller.options.gain: unknown key"


# --- plug-in contracts: hook signatures, learnable controllers, old import names ---------
def test_hook_signatures_are_checked_when_a_plugin_loads(monkeypatch):
    from icpwb.cosim.plugins import ControllerPlugin, LearnerPlugin

    class MissingArgs(ControllerPlugin):
        def build(self, options, io):
            return None

    class ExtraRequired(ControllerPlugin):
        def build(self, options, reference, io, ctx, colour):
            return None

    class ExtraOptional(ControllerPlugin):  # fits: called with four arguments
        def build(self, options, reference, io, ctx, colour="red", *more, **named):
            return None

    class KeywordOnly(LearnerPlugin):
        def attach(self, controller, options, ctx):
            return controller

        def check(self, *, options, ctx):
            return None

    class NoAttach:
        options_model = None

        def check(self, options, ctx):
            return None

    for name, cls in [("missing", MissingArgs), ("extra", ExtraRequired), ("fits", ExtraOptional)]:
        monkeypatch.setitem(plugins._extra[plugins.CONTROLLERS], name, cls)
    for name, cls in [("kwonly", KeywordOnly), ("noattach", NoAttach)]:
        monkeypatch.setitem(plugins._extra[plugins.LEARNERS], name, cls)
    with pytest.raises(plugins.PluginError) as err:
        plugins.load(plugins.CONTROLLERS, "missing")
    assert str(err.value) == ("icpwb.controllers 'missing': hook 'build' is build(options, io) "
                              "(too many positional arguments), expected "
                              "build(options, reference, io, ctx)")
    with pytest.raises(plugins.PluginError, match=r"^icpwb\.controllers 'extra': hook 'build' is "
                       r"build\(options, reference, io, ctx, colour\) \(missing a required "
                       r"argument: 'colour'\), expected build\(options, reference, io, ctx\)$"):
        plugins.load(plugins.CONTROLLERS, "extra")
    assert isinstance(plugins.load(plugins.CONTROLLERS, "fits"), ExtraOptional)
    with pytest.raises(plugins.PluginError, match=r"^icpwb\.learners 'kwonly': hook 'check' is "
                       r"check\(\*, options, ctx\) .*, expected check\(options, ctx\)$"):
        plugins.load(plugins.LEARNERS, "kwonly")
    with pytest.raises(plugins.PluginError, match=r"^icpwb\.learners 'noattach': its NoAttach has "
                       r"no hook 'attach' \(see icpwb\.cosim\.plugins\.LearnerPlugin\)$"):
        plugins.load(plugins.LEARNERS, "noattach")


def test_supports_learning_follows_from_the_built_class(monkeypatch):
    """A third party's controller class with the members of LearnableController may be
    driven by a learner; the scenario refuses learning over one that lacks them."""
    from wbtest_learning import FakeTracking

    from icpwb.cosim.plugins import ControllerPlugin

    class Drivable(ControllerPlugin):
        controller_class = FakeTracking

        def build(self, options, reference, io, ctx):
            return FakeTracking()

    class Undrivable(ControllerPlugin):
        controller_class = type("Plain", (), {"measurements": [], "actuators": [],
                                              "log_channels": [], "dt": 0.01})

    assert plugins.supports_learning(Drivable) and plugins.supports_learning(Drivable())
    assert plugins.missing_members(Undrivable.controller_class, plugins.LearnableController) == [
        "shape", "pending", "on_period", "reset", "step", "summary", "request_shape"]
    assert not plugins.supports_learning(Undrivable) and not plugins.supports_learning(object())
    monkeypatch.setitem(plugins._extra[plugins.CONTROLLERS], "undrivable", Undrivable)
    data = _tracking(learning={})
    data["controller"] = {"type": "undrivable"}
    del data["reference"]
    with pytest.raises(ScenarioError, match=r"learning: the 'undrivable' controller cannot be "
                                            r"driven by a learner"):
        parse_scenario(data, "t.yaml")


OLD_IMPORTS = {  # plug-in module -> (its import, old name, icpwb name)
    "old_cosim": ("from cosim.plugins import ControllerPlugin", "cosim.plugins",
                  "icpwb.cosim.plugins"),
    "old_moved": ("from cosim.scenario import Strict", "cosim.scenario",
                  "icpwb.cosim.config.scenario"),
    "old_control": ("from control.tracking import TrackingController", "control.tracking",
                    "icpwb.control.tracking"),
    "old_control_from": ("from control import tracking", "control.tracking",
                         "icpwb.control.tracking"),
    "old_learning": ("import learning.bo", "learning.bo", "icpwb.learning.bo"),
    "old_models_fmu": ("from models_fmu.build import build_all", "models_fmu.build",
                       "icpwb.models_fmu.build"),
}


@pytest.fixture()
def old_names_package(tmp_path) -> Path:
    site = tmp_path / "site_old"
    pkg = site / "wbold"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    lines = []
    for mod, (statement, _, _) in OLD_IMPORTS.items():
        (pkg / f"{mod}.py").write_text(f"{statement}\n\n\nclass Plugin:\n    pass\n")
        lines.append(f"{mod} = wbold.{mod}:Plugin")
    (pkg / "badsig.py").write_text(
        "from icpwb.cosim.plugins import ControllerPlugin\n\n\n"
        "class Plugin(ControllerPlugin):\n    def build(self, options, io):\n        return None\n")
    lines.append("badsig = wbold.badsig:Plugin")
    info = site / "wbold-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: wbold\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[icpwb.controllers]\n" + "\n".join(lines) + "\n")
    return site


def test_a_plugin_written_against_the_old_names_is_told_the_new_ones(tmp_path, old_names_package):
    """Through `icpwb run`: exit 2 and one line naming the plug-in, its old import and the
    icpwb module it is (python-control's `control` is installed beside the workbench)."""
    import importlib.util

    assert importlib.util.find_spec("control") is not None  # python-control, a test extra
    for kind, (_, old, new) in [*OLD_IMPORTS.items(), ("badsig", (None, None, None))]:
        data = _tracking()
        data["controller"] = {"type": kind}
        del data["reference"]
        path = tmp_path / f"{kind}.yaml"
        path.write_text(yaml.safe_dump(data))
        proc = _icpwb(old_names_package, "run", path, cwd=tmp_path)
        assert proc.returncode == 2, proc.stderr
        if kind == "badsig":
            expected = (f"icpwb: error: {kind}.yaml: controller.type: icpwb.controllers 'badsig' "
                        f"(wbold.badsig:Plugin): hook 'build' is build(options, io) (too many "
                        f"positional arguments), expected build(options, reference, io, ctx)")
        else:
            expected = (f"icpwb: error: {kind}.yaml: controller.type: plug-in '{kind}' "
                        f"(wbold.{kind}:Plugin): imports '{old}', which is now '{new}'")
        assert proc.stderr.strip() == expected


def test_the_printed_summary_takes_each_plugins_lines_and_survives_a_broken_hook(capsys):
    from icpwb.cosim.cli import print_summary

    class Lines:
        def summary_lines(self, summary):
            return [f"beats {summary['icp']['beats']}"]

    class Broken:
        def summary_lines(self, summary):
            return summary["nope"]

    s = {"scenario": "s", "status": "complete", "icp": {"beats": 3, "beat_mean_mmHg": 15.0,
                                                        "beat_p2p_mmHg": 1.0},
         "constraint_violations": {"icp": 0}, "run_file": "r.h5"}
    print_summary(s, [Broken(), Lines(), object()])
    assert capsys.readouterr().out.splitlines()[1:] == [
        "  ICP per beat: mean 15.000 mmHg, peak-to-peak 1.000 mmHg over 3 beats",
        "  warning: Broken.summary_lines raised KeyError: 'nope'",
        "  beats 3",
        "  constraint violations: icp 0",
        "  run file: r.h5"]
