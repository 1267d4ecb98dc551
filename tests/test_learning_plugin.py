"""The learner plug-ins (icpwb.learning.plugin): options, cross-checks, attaching, and a third
party's learner in the same loop. Unit level: a stand-in tracking controller, no FMUs."""
from __future__ import annotations

import h5py
import pytest
from pydantic import ValidationError

from icpwb.cosim import plugins
from icpwb.cosim.plugins import LimitView, PluginError, Roles, RunContext
from icpwb.errors import ConfigError
from icpwb.cosim.run.runner import make_controller
from icpwb.cosim.config.scenario import SCENARIO_DIR, ScenarioError, load_scenario, parse_scenario
from icpwb.learning.io import IterationRow, read_posterior, read_table
from icpwb.learning.loop import LearningController
from icpwb.learning.plugin import EpisodicLearnerPlugin, GPUCBPlugin, LearningOptions
from wbtest_learning import FakeTracking, H5Sink, drive

LIMITS = {"position": LimitView("Drive.position", 0.0, 2.6)}


def _ctx(roles=None, limits=LIMITS, say=lambda text: None) -> RunContext:
    return RunContext(period=0.01, seed=3, base_dir=".", roles=Roles(
        {"icp": "Brain.icp"} if roles is None else roles), limits=limits, say=say)


def test_gp_ucb_is_the_registered_default():
    plugin = plugins.load(plugins.LEARNERS, "gp_ucb")
    assert isinstance(plugin, GPUCBPlugin) and plugin.options_model is LearningOptions


@pytest.mark.parametrize("section, message", [
    ({"delay_s": [0.2, 0.1]}, "delay_s: lower bound 0.2 must be below upper bound 0.1"),
    ({"iterations": 4, "random_points": 5}, "random_points must not exceed iterations"),
    ({"iterations": 0}, "greater than or equal to 1"),
    ({"iterations": True}, "not a boolean"),
    ({"beta": float("inf")}, "finite"),
    ({"energy": "max"}, "'sum', 'mean', 'mean_shift' or 'mean_rise'"),
    ({"periodz": 3}, "Extra inputs are not permitted"),
])
def test_options_are_refused_with_a_reason(section, message):
    with pytest.raises(ValidationError, match=message):
        LearningOptions(**section)


def test_check_needs_the_icp_role_and_a_reachable_magnitude():
    plugin, ok = GPUCBPlugin(), LearningOptions()
    plugin.check(ok, _ctx())
    plugin.check(LearningOptions(magnitude_mm=(0.2, 5.0)), _ctx(limits={}))  # no position limit
    with pytest.raises(PluginError, match="learning needs the role 'icp'"):
        plugin.check(ok, _ctx(roles={}))
    with pytest.raises(ValueError, match=r"^learning.magnitude_mm: upper bound 2.7 mm breaks "
                                         r"the position limit 2.6 mm$"):
        plugin.check(LearningOptions(magnitude_mm=(0.2, 2.7)), _ctx())


def test_attach_checks_the_controller_and_its_baseline(monkeypatch):
    plugin = GPUCBPlugin()

    class Plain:  # steps, but cannot be driven
        measurements, actuators, log_channels = ["A.x"], ["A.u"], []

    with pytest.raises(ConfigError, match=r"^learning: the controller Plain cannot be driven by "
                                          r"a learner: it has no dt, shape, pending, on_period, "
                                          r"reset, step, summary, request_shape \(see "
                                          r"icpwb\.cosim\.plugins\.LearnableController\)$"):
        plugin.attach(Plain(), LearningOptions(), _ctx())
    monkeypatch.delattr(FakeTracking, "request_shape")  # one member less: named alone
    with pytest.raises(ConfigError, match=r": it has no request_shape \(see"):
        plugin.attach(FakeTracking(), LearningOptions(), _ctx())
    monkeypatch.undo()
    high = LearningOptions(magnitude_mm=(0.2, 2.2))
    plugin.check(high, _ctx())  # any baseline up to 0.4 mm would allow it ...
    with pytest.raises(ValueError, match="upper bound 2.2 mm breaks the position limit"):
        plugin.attach(FakeTracking(), high, _ctx())  # ... the controller's 0.63 mm does not
    ctrl = plugin.attach(FakeTracking(), LearningOptions(), _ctx(roles={"icp": "Skull.p"}))
    assert isinstance(ctrl, LearningController) and ctrl.measurements[-1] == "Skull.p"


@pytest.mark.parametrize("section, message", [
    ({"delay_s": [0.2, 0.1]}, "m.yaml: learning: delay_s: lower bound 0.2"),
    ({"iterations": 2.5}, "m.yaml: learning.iterations: "),
    ({"learner": "nope"}, "m.yaml: learning.learner: no learner named 'nope'"),
    ({"magnitude_mm": [0.2, 2.7]}, "m.yaml: learning.magnitude_mm: upper bound 2.7 mm"),
])
def test_scenario_errors_name_the_field(section, message):
    loaded = load_scenario(SCENARIO_DIR / "modulation_90bpm.yaml")
    raw = dict(loaded.raw, learning=dict(loaded.raw["learning"], **section))
    with pytest.raises(ScenarioError, match=f"^{message}"):
        parse_scenario(raw, "m.yaml", loaded.base_dir)


def test_the_baseline_check_runs_when_the_controller_is_built():
    """2.2 mm fits below 2.6 mm from a low baseline, so the scenario loads; the tracking
    controller's 0.63 mm baseline then refuses it, before any FMU is loaded."""
    loaded = load_scenario(SCENARIO_DIR / "modulation_90bpm.yaml")
    raw = dict(loaded.raw, learning=dict(loaded.raw["learning"], magnitude_mm=[0.2, 2.2]))
    with pytest.raises(ScenarioError, match="learning.magnitude_mm: upper bound 2.2 mm breaks"):
        make_controller(parse_scenario(raw, "m.yaml", loaded.base_dir))


class ListLearner:
    """A third party's learner: tries the thetas it is given, in order."""

    def __init__(self, thetas):
        self.thetas, self.told = list(thetas), []

    def ask(self, context):
        assert context["rr_s"] == pytest.approx(1.0)
        return list(self.thetas[len(self.told)])

    def tell(self, theta, context, J, info):
        self.told.append((theta, J, dict(info)))

    def state(self):
        return {"told": len(self.told)}


THETAS = [(0.0, 0.4), (0.08, 0.83), (0.15, 1.1)]


class ListPlugin(EpisodicLearnerPlugin):
    def make_learner(self, options, seed):
        return ListLearner(THETAS)


def test_a_third_party_learner_runs_in_the_same_loop(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(plugins._extra[plugins.LEARNERS], "listed", ListPlugin)
    plugin, lines = plugins.load(plugins.LEARNERS, "listed"), []
    options = LearningOptions(iterations=3, random_points=1, periods=2, baseline_periods=2,
                              final_periods=2)
    tracking = FakeTracking()
    ctrl = plugin.attach(tracking, options, _ctx(say=lines.append))
    with h5py.File(tmp_path / "run.h5", "w") as f:
        ctrl.open_results(H5Sink(f))
        ctrl.reset(None)
        drive(ctrl, tracking)
        assert ctrl.finished and len(lines) == 5  # baseline, 3 iterations, final
        it = read_table(f, IterationRow)
        assert list(zip(it.delay_s, it.magnitude_mm)) == THETAS
        assert read_posterior(f) is None  # this learner has no posterior to show
    told = ctrl.learner.told
    assert [t for t, _, _ in told] == [list(x) for x in THETAS]
    best = max(told, key=lambda x: x[1])
    assert best[0] == list(THETAS[1])  # the doubling point wins
    assert best[2]["amplification"] == pytest.approx(2.0, abs=0.05) and best[2]["settled"] == 1
    assert ctrl.summary()["learner"] == {"told": 3}
    assert capsys.readouterr().err == ""


def test_learner_plugins_write_their_summary_lines():
    from icpwb.learning.learners import ContextualUCBPlugin

    summary = {"learning": {"iterations": 4, "theta_best": {"delay_s": 0.0812, "magnitude_mm": 0.9}},
               "icp": {"baseline_mean_mmHg": 15.0, "baseline_p2p_mmHg": 1.0,
                       "actuated_mean_mmHg": 15.15, "actuated_p2p_mmHg": 2.05,
                       "amplification": 2.05, "max_mean_increase_pct": 1.0}}
    final = ["ICP baseline: mean 15.000 mmHg, peak-to-peak 1.000 mmHg; actuated: mean 15.150 "
             "mmHg, peak-to-peak 2.050 mmHg",
             "amplification 2.050, max mean increase 1.00 %, after 4 iterations; best delay "
             "0.081 s, magnitude 0.900 mm"]
    assert GPUCBPlugin().summary_lines(summary) == final
    assert ContextualUCBPlugin().summary_lines(summary) == final  # no schedule: the same
    summary["icp"] |= {"amplification_amp": 1.5, "max_mean_increase_vs_rest_pct": 1.25}
    assert GPUCBPlugin().summary_lines(summary)[1] == (
        "amplification 2.050 (AMP 1.500), max mean increase 1.00 % (1.25 % against the rest "
        "before it), after 4 iterations; best delay 0.081 s, magnitude 0.900 mm")
    assert GPUCBPlugin().summary_lines({"learning": {}, "icp": {"beats": 3}}) == []  # not done
    stage = {"label": "rest", "heart_rate_bpm": [59.5, 60.5], "trained": True,
             "amplification": 1.9876, "max_mean_increase_pct": 0.5}
    lines = ContextualUCBPlugin().summary_lines({"learning": {"iterations": 6, "evaluation": [stage]}})
    assert lines == ["6 iterations; per stage (contextual | theta* of the first stage):",
                     "  rest                   59.5-  60.5 BPM trained  amplification 1.988, "
                     "max mean increase 0.50 % | nan, nan %"]
