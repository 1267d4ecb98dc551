"""The documentation holds: README's shape, links, commands, paths, the scenario
reference against the pydantic models, and the plug-in example that docs/plugins.md runs."""
from __future__ import annotations

import contextlib
import importlib
import io
import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from icpwb.cosim.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
PAGES = [README, *DOCS]
EXAMPLE = ROOT / "docs" / "examples" / "hold_plugin"
COMMANDS = [
    "python3 -m venv .venv && .venv/bin/pip install -e . && .venv/bin/icpwb run",
    "python3 -m venv .venv && .venv/bin/pip install -e '.[test]' && .venv/bin/python -m pytest -q",
]
GROUPS = {"icpwb.controllers", "icpwb.learners", "icpwb.reports", "icpwb.commands"}  # entry points
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def _code_blocks(page: Path, langs=("bash", "sh", "")) -> list[str]:
    return [body for lang, body in FENCE.findall(page.read_text()) if lang in langs]


def _shell_lines(page: Path) -> list[str]:
    """Command lines of the page's shell blocks, a backslash continuation joined."""
    joined = [block.replace("\\\n", " ") for block in _code_blocks(page, ("bash", "sh"))]
    return [ln.strip() for block in joined for ln in block.splitlines()
            if ln.strip() and not ln.strip().startswith("#")]


def _icpwb_argv(line: str) -> list[str] | None:
    """The arguments of an `icpwb ...` command line (env assignments and comments dropped)."""
    words = shlex.split(line, comments=True)
    while words and re.fullmatch(r"[A-Z_]+=\S*", words[0]):
        words = words[1:]
    return words[1:] if words and words[0] == "icpwb" else None


def test_readme_is_short_and_starts_with_the_two_commands():
    text = README.read_text()
    assert len(text.splitlines()) <= 300
    first = FENCE.search(text)
    assert first is not None
    assert first.group(2).strip().splitlines() == COMMANDS
    assert text[:first.start()].strip() == "# icp-workbench"  # nothing ahead of them but the title
    ci = (ROOT / ".ci" / "run").read_text()
    assert COMMANDS[1] in ci


def test_the_tour_activates_the_environment_first():
    tour = README.read_text().split("## A 5-minute tour", 1)[1]
    assert _shell_lines_of(tour)[0] == "source .venv/bin/activate"


def _shell_lines_of(text: str) -> list[str]:
    return [ln.strip() for lang, body in FENCE.findall(text) if lang == "bash"
            for ln in body.splitlines() if ln.strip()]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_relative_link_points_to_an_existing_file(page):
    missing = []
    for target in LINK.findall(page.read_text()):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue
        path = (page.parent / target.split("#", 1)[0]).resolve()
        if not path.exists():
            missing.append(target)
    assert missing == []


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_icpwb_command_parses_with_the_real_parser(page):
    parser = build_parser()
    bad = []
    for line in _shell_lines(page):
        argv = _icpwb_argv(line)
        if argv is None:
            continue
        try:
            args = parser.parse_args(argv)
        except SystemExit:
            bad.append(line)
            continue
        assert callable(args.func), line
    assert bad == []


def test_every_documented_subcommand_is_a_real_one():
    """`icpwb <word>` anywhere in a code block or in inline code names a subcommand."""
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    known = set(sub.choices)
    fmu_sub = next(a for a in sub.choices["fmu"]._actions if a.dest == "fmu_cmd")
    named = set()
    for page in PAGES:
        for m in re.finditer(r"`icpwb ([a-z][a-z-]*)(?: ([a-z]+))?", page.read_text()):
            named.add((m.group(1), m.group(2)))
        for line in _shell_lines(page):
            argv = _icpwb_argv(line)
            if argv and not argv[0].startswith("-"):
                named.add((argv[0], argv[1] if len(argv) > 1 else None))
    wrong = [w for w, _ in named if w not in known]
    wrong += [f"fmu {s}" for w, s in named if w == "fmu" and s not in fmu_sub.choices]
    assert named and wrong == []
    # --help of each one exits 0: the subcommand's own parser answers, nothing runs
    for word, second in sorted(named, key=str):
        argv = [word, *([second] if word == "fmu" else []), "--help"]
        with contextlib.redirect_stdout(io.StringIO()) as text, pytest.raises(SystemExit) as done:
            build_parser().parse_args(argv)
        assert done.value.code == 0 and "usage: icpwb" in text.getvalue(), argv


def test_every_file_mentioned_exists():
    missing = []
    for page in PAGES:
        text = page.read_text()
        for path in set(re.findall(r"(?<![\w/.])((?:scenarios|scripts|benchmarks|tests|cosim|control|learning"
                                   r"|models_fmu|docs)/[\w./-]+\.(?:yaml|py|json|c|mo|png|toml))", text)):  # pages: the link test
            if not (ROOT / path).is_file():
                missing.append(f"{page.name}: {path}")
        for file, name in set(re.findall(r"\b(test_\w+\.py)::(test_\w+?)\*?`", text)):
            source = (ROOT / "tests" / file).read_text() if (ROOT / "tests" / file).is_file() else ""
            if not re.search(rf"^def {name}", source, re.M):
                missing.append(f"{page.name}: {file}::{name}")
    assert missing == []


def test_every_icpwb_name_mentioned_resolves():
    """`icpwb.cosim.fmi.units.ROLE_UNITS`, `icpwb.learning.plugin.EpisodicLearnerPlugin`, ...:
    a module, or an attribute of one."""
    wrong = []
    for page in PAGES:
        for name in set(re.findall(r"\b(icpwb(?:\.\w+)+)", page.read_text())) - GROUPS:
            parts = name.split(".")
            for cut in range(len(parts), 0, -1):
                try:
                    obj = importlib.import_module(".".join(parts[:cut]))
                    break
                except ImportError:
                    continue
            try:
                for attr in parts[cut:]:
                    obj = getattr(obj, attr)
            except AttributeError:
                wrong.append(f"{page.name}: {name}")
    assert wrong == []


def test_the_scenario_reference_names_every_field_of_every_model():
    from icpwb.control.plugin import ReferenceSpec, TrackingOptions
    from icpwb.cosim.config import scenario as sc, signals
    from icpwb.learning.learners import ContextualLearningOptions, SafeLearningOptions
    from icpwb.learning.plugin import LearningOptions
    from icpwb.learning.schedule import Stage

    models = [sc.Scenario, sc.PlantSpec, sc.FMUSpec, sc.SolverSpec, sc.ConnectionSpec, sc.Limit,
              sc.ControllerSpec, sc.OutputSpec, signals.Signal, signals.Steps, signals.Ramp,
              signals.Sine, signals.Table, signals.RandomWalk, ReferenceSpec, TrackingOptions,
              LearningOptions, ContextualLearningOptions, SafeLearningOptions, Stage]
    text = (ROOT / "docs" / "scenarios.md").read_text()
    missing = [f"{m.__name__}.{f.alias or name}" for m in models
               for name, f in m.model_fields.items() if f"`{f.alias or name}`" not in text
               and f"{f.alias or name} (" not in text]
    assert missing == []
    # and its defaults are the models' (the top-level tables: key | default | meaning)
    for m, section in [(sc.PlantSpec, "## `plant`"), (sc.OutputSpec, "## `output`"),
                       (TrackingOptions, "### `controller.options`"),
                       (ReferenceSpec, "### `reference`"), (LearningOptions, "### `gp_ucb`")]:
        table = text.split(section, 1)[1].split("\n#", 1)[0]
        for name, f in m.model_fields.items():
            default = f.get_default(call_default_factory=True)
            if f.is_required() or default is None:
                continue
            row = re.search(rf"^\| `{f.alias or name}` \| `([^`]*)` \|", table, re.M)
            assert row, f"{m.__name__}.{name}: no row with a default"
            want = list(default) if isinstance(default, tuple) else default
            cell = row.group(1)
            shown = json.loads(cell) if cell[:1] in "[{0123456789-" or cell in ("true", "false") \
                else cell
            assert shown == want, f"{m.__name__}.{name}: documented {shown!r}, model {want!r}"


def test_the_figure_is_a_small_png_of_the_report():
    img = ROOT / "docs" / "img" / "final_modulation.png"
    assert img.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert img.stat().st_size < 200_000
    assert "docs/img/final_modulation.png" in README.read_text()
    assert sorted(p.name for p in (ROOT / "docs" / "img").iterdir()) == ["final_modulation.png", "robustness_map.png"]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_no_history(page):
    """Say what is, not what changed."""
    text = page.read_text()
    found = re.findall(r"(?i)\bissue \d+|\bpreviously\b|\bformerly\b|\bthe former\b|\bbefore these"
                       r"|\bno longer (?!than)|\bnow\b|\bused to\b", text)
    assert found == []


# ------------------------------------------------------------- the plug-in example
def _example_env(tmp_path: Path) -> dict:
    """The example package as pip would register it: its module on the path and a
    dist-info with its entry points (the same file pip writes from its pyproject)."""
    site = tmp_path / "site"
    info = site / "icpwb_hold_example-0.1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: icpwb-hold-example\nVersion: 0.1.0\n")
    text = (EXAMPLE / "pyproject.toml").read_text()
    groups = re.findall(r'\[project\.entry-points\."([\w.]+)"\]\n((?:\w+ = "[\w.:]+"\n?)+)', text)
    (info / "entry_points.txt").write_text(
        "".join(f"[{g}]\n{body.strip()}\n\n" for g, body in groups).replace('"', ""))
    path = os.pathsep.join([str(site), str(EXAMPLE)])
    return dict(os.environ, PYTHONPATH=path)


def _icpwb(args: list[str], env: dict, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "icpwb.cosim.cli", *args], env=env, cwd=cwd,
                          capture_output=True, text=True, timeout=600)


def test_the_plugin_example_registers_and_runs(tmp_path, fmu_dir):
    env = _example_env(tmp_path) | {"ICPWB_FMU_DIR": str(fmu_dir)}
    out = _icpwb(["plugins"], env, tmp_path)
    assert out.returncode == 0, out.stderr
    groups = dict(line.split(": ", 1) for line in out.stdout.splitlines())
    assert "hold" in groups["icpwb.controllers"].split(", ")
    assert "random_search" in groups["icpwb.learners"].split(", ")
    assert "hold" in groups["icpwb.reports"].split(", ")

    runs = {}
    for name in ("hold", "hold_python"):
        out = _icpwb(["run", str(EXAMPLE / f"{name}.yaml"), "--out", str(tmp_path / "runs")], env, tmp_path)
        assert out.returncode == 0, out.stderr
        runs[name] = tmp_path / "runs" / name / "run.h5"
    with h5py.File(runs["hold"], "r") as f:
        measured = f["controller/measured.Motor.position"][:]
        error = f["controller/error_mm"][:]
        command = f["controller/command.Motor.current"][:]
        position = f["traces/Motor.position"][:]
        # the plug-in's contract as wired: e = 0.8 - y, u = 2 e, both recorded as written
        np.testing.assert_array_equal(error, 0.8 - measured)
        np.testing.assert_array_equal(command, 2.0 * error)
        # a P controller settles short of its target, above where it started
        assert position[0] == pytest.approx(0.63) and 0.70 < position[-1] < 0.8
        hold_traces = {k: f[f"traces/{k}"][:] for k in f["traces"]}
    with h5py.File(runs["hold_python"], "r") as f:  # the same class, loaded as type: python
        for k, v in hold_traces.items():
            np.testing.assert_array_equal(f[f"traces/{k}"][:], v, err_msg=k)

    out = _icpwb(["report", str(runs["hold"])], env, tmp_path)
    assert out.returncode == 0, out.stderr
    table = (runs["hold"].parent / "report" / "hold.md").read_text()
    assert f"| {error[-1]:.4f} |" in table
