"""`icpwb report` on real run files: names, panel order, time windows, per-beat envelopes,
per-beat and learning-curve figures, overlays of runs, and a batch's metrics against its
swept values (from a batch.csv written here from real runs' summaries)."""
from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from icpwb.cosim.cli import main
from icpwb.cosim.config.scenario import SCENARIO_DIR, load_scenario, parse_scenario
from icpwb.cosim.results.figures import axes_width_px, pyplot
from icpwb.cosim.results.report import (BATCH_COLUMNS, draw_batch, draw_beats, draw_icp_overlay,
                                        draw_traces, make_report, read_batch)
from icpwb.cosim.run.runner import run_scenario
from icpwb.learning.report import draw_learning_curve

HR = "plant.fmus.Phantom.parameters.heart_rate"
POSITION = "plant.inputs.Balloon.position"


def _variant(name: str, template: str, duration: float, **changes) -> object:
    loaded = load_scenario(SCENARIO_DIR / f"{template}.yaml")
    raw = dict(loaded.raw, name=name, duration=duration)
    for key, value in changes.items():
        raw[key] = dict(raw[key], **value) if isinstance(value, dict) else value
    return parse_scenario(raw, name, loaded.base_dir)


def _phantom(hr: float) -> dict:
    return {"Phantom": {"path": "builtin:Phantom", "parameters": {"heart_rate": hr}}}


@pytest.fixture(scope="module")
def runs(fmu_dir, tmp_path_factory) -> dict[str, Path]:
    """A 100 s plant-only run (its beats merge at the figure's width), a 5 s tracking run,
    a short learning run and a 2 x 2 sweep of 3 s plant-only runs."""
    out = tmp_path_factory.mktemp("reports")
    made = {}
    long = _variant("plant_long", "plant_only", 100.0)
    made["plant"] = run_scenario(long, out)
    made["tracking"] = run_scenario(_variant("track_short", "tracking_offset_free_mpc", 5.0), out)
    loaded = load_scenario(SCENARIO_DIR / "modulation_90bpm.yaml")
    raw = dict(loaded.raw, name="learn_short")
    raw["learning"] = dict(raw["learning"], iterations=4, random_points=2, periods=2,
                           baseline_periods=3, final_periods=3, max_settle_periods=8)
    made["learning"] = run_scenario(parse_scenario(raw, "learn_short", loaded.base_dir), out)
    base = load_scenario(SCENARIO_DIR / "plant_only.yaml")
    sweep = out / "sweep"
    for hr in (60, 90):
        for pos in (0.63, 0.9):
            raw = dict(base.raw, name=f"plant_only-heart_rate={hr}-position={pos}", duration=3.0)
            raw["plant"] = dict(raw["plant"], fmus=dict(raw["plant"]["fmus"], **_phantom(hr)),
                                inputs={"Balloon.position": pos})
            made[("sweep", hr, pos)] = run_scenario(parse_scenario(raw, raw["name"], base.base_dir),
                                                    sweep)
    return {k: Path(s["run_file"]) for k, s in made.items()}


def _close(fig) -> None:
    pyplot().close(fig)


def _drawn_points(ax) -> int:
    """Points of every line and filled band on the axes."""
    lines = sum(len(line.get_xdata()) for line in ax.lines)
    bands = sum(len(p.vertices) for c in ax.collections for p in c.get_paths())
    return lines + bands


def test_single_run_report_names_its_figures(runs, tmp_path):
    made = {p.name for p in make_report(runs["tracking"], tmp_path)}
    assert {"traces.png", "traces.pdf", "icp_per_beat.png", "icp_per_beat.pdf",
            "fig3_tracking_track_short.png", "fig3_tracking_track_short.pdf",
            "summary.md", "tracking.md", "beats.csv"} <= made
    assert all((tmp_path / name).stat().st_size > 0 for name in made)
    made = {p.name for p in make_report(runs["tracking"], tmp_path / "w", t0=1.0, t1=3.5)}
    assert {"traces_t1-3.5s.png", "icp_per_beat_t1-3.5s.png",
            "fig3_tracking_track_short_t1-3.5s.png"} <= made


def test_summary_md_labels_the_tick_count_as_a_count(runs, tmp_path):
    make_report(runs["tracking"], tmp_path)
    rows = dict(line.strip("|").split("|")[:2] for line in
                (tmp_path / "summary.md").read_text().splitlines()[2:])
    rows = {k.strip(): v.strip() for k, v in rows.items()}
    assert rows["controller ticks timed"] == "500"  # 5 s at a 10 ms period
    assert all("µs" in k for k in rows if k.startswith("controller tick time"))
    assert not any(("us]" in k or "µs" in k) and "timed" in k for k in rows)
    with h5py.File(runs["tracking"], "r") as f:
        n = len(f["controller"]["time_us"])
    assert n == 500


def test_icp_is_the_top_panel_then_the_roles(runs):
    with h5py.File(runs["tracking"], "r") as f:
        fig = draw_traces(f)
        labels = [ax.get_ylabel() for ax in fig.axes]
        n = len(f["traces"]) - 1
    _close(fig)
    assert len(labels) == n
    order = ["Phantom.icp", "Motor.position", "Motor.velocity", "Motor.current", "Phantom.ecg",
             "Balloon.volume"]
    assert [next(ch for ch in order if ch in label) for label in labels[:6]] == order
    assert labels[0].startswith("ICP") and "[mmHg]" in labels[0]


def test_a_window_limits_every_panel_and_draws_its_samples(runs):
    t0, t1 = 10.0, 13.0
    with h5py.File(runs["plant"], "r") as f:
        time = f["traces"]["time"][:]
        icp = f["traces"]["Phantom.icp"][:]
        fig = draw_traces(f, t0, t1)
    inside = (time >= t0) & (time <= t1)
    for ax in fig.axes:
        assert ax.get_xlim() == (t0, t1)
        (line,) = ax.lines  # every sample: three beats get hundreds of pixels each
        x = line.get_xdata()
        assert t0 <= x.min() and x.max() <= t1 and len(x) == inside.sum()
    np.testing.assert_array_equal(fig.axes[0].lines[0].get_ydata(), icp[inside])
    _close(fig)


def test_a_long_window_draws_the_per_beat_envelope(runs):
    with h5py.File(runs["plant"], "r") as f:
        time = f["traces"]["time"][:]
        icp = f["traces"]["Phantom.icp"][:]
        starts, means = f["beats"]["start_s"][:], f["beats"]["mean"][:]
        fig = draw_traces(f)
    top = fig.axes[0]
    width = axes_width_px(top)
    assert len(starts) > width / 12  # the beats would get fewer than 12 pixels each
    for ax in fig.axes:  # a band and a mean line per panel, a few points per beat
        assert len(ax.collections) == 1 and len(ax.lines) == 1
        assert _drawn_points(ax) <= 8 * (len(starts) + 2) < len(time) / 50
    # The mean line: each whole beat's mean, as /beats has it (computed there by masks).
    y = top.lines[0].get_ydata()
    assert len(y) == len(means) - 1  # /beats keeps no end of its last beat
    np.testing.assert_allclose(y, means[:-1], rtol=0, atol=1e-12)
    # The band: min and max of the samples of each beat, by hand.
    k = 10
    beat = (time >= starts[k]) & (time < starts[k + 1])
    verts = top.collections[0].get_paths()[0].vertices
    at = verts[np.isclose(verts[:, 0], time[beat][0])][:, 1]
    assert np.isclose(at, icp[beat].min()).any() and np.isclose(at, icp[beat].max()).any()
    _close(fig)


def test_without_beats_a_long_window_draws_min_max_per_pixel_bin(runs, tmp_path):
    """A run without an ECG role (and so without /beats): bins of two pixel columns."""
    run = tmp_path / "run.h5"
    shutil.copy(runs["plant"], run)
    with h5py.File(run, "r+") as f:
        roles = json.loads(f.attrs["roles"])
        del roles["ecg"]
        f.attrs["roles"] = json.dumps(roles)
        del f["beats"]
    with h5py.File(run, "r") as f:
        time = f["traces"]["time"][:]
        icp = f["traces"]["Phantom.icp"][:]
        fig = draw_traces(f)
    top = fig.axes[0]
    bins = int(axes_width_px(top) / 2)
    assert len(top.lines[0].get_xdata()) == bins  # one mean per bin
    assert _drawn_points(top) <= 8 * bins < len(time) / 20
    verts = top.collections[0].get_paths()[0].vertices
    assert np.isclose(verts[:, 1].max(), icp.max()) and np.isclose(verts[:, 1].min(), icp.min())
    _close(fig)


def test_a_window_outside_the_run_is_one_line_error(runs, capsys):
    assert main(["report", str(runs["tracking"]), "--t0", "4", "--t1", "2"]) == 1
    assert main(["report", str(runs["tracking"]), "--t0", "50", "--t1", "60"]) == 1
    err = capsys.readouterr().err.splitlines()
    assert err == ["icpwb: error: time window --t0 4 --t1 2: t1 must be greater than t0",
                   "icpwb: error: time window --t0 50 --t1 60 lies outside the recorded 0 .. 5 s"]


def test_per_beat_figure_draws_the_beats_table_in_its_window(runs):
    t0, t1 = 20.0, 60.0
    with h5py.File(runs["plant"], "r") as f:
        b = {k: f["beats"][k][:] for k in ("start_s", "mean", "p2p")}
        fig = draw_beats(f, t0, t1)
    ax_m, ax_a = fig.axes
    sel = (b["start_s"] >= t0) & (b["start_s"] <= t1)
    assert 39 <= sel.sum() <= 41  # 60 BPM
    np.testing.assert_array_equal(ax_m.lines[0].get_xdata(), b["start_s"][sel])
    np.testing.assert_array_equal(ax_m.lines[0].get_ydata(), b["mean"][sel])
    np.testing.assert_array_equal(ax_a.lines[0].get_ydata(), b["p2p"][sel])
    assert "mean ICP" in ax_m.get_ylabel() and "peak-to-peak" in ax_a.get_ylabel()
    assert ax_a.get_xlim() == (t0, t1)
    _close(fig)


def test_learning_curve_is_j_and_its_running_best(runs, tmp_path):
    with h5py.File(runs["learning"], "r") as f:
        J = f["learning"]["iterations"]["J"][:]
        numbers = f["learning"]["iterations"]["iteration"][:]
        fig = draw_learning_curve(f)
    (ax,) = fig.axes
    best = [max(J[:k + 1]) for k in range(len(J))]  # J is maximised
    (step,) = [line for line in ax.lines if line.get_label() == "best J so far"]
    np.testing.assert_array_equal(step.get_xdata(), numbers)
    np.testing.assert_array_equal(step.get_ydata(), best)
    assert ax.get_xlabel() == "iteration" and ax.get_ylabel() == "J"
    _close(fig)
    made = {p.name for p in make_report(runs["learning"], tmp_path)}
    assert {"learning_curve.png", "fig4_bo_posterior.png", "fig5_bo_iterations.png",
            "fig6_final_modulation.png", "learning_table.md"} <= made


def test_overlay_draws_the_icp_of_each_run(runs, tmp_path):
    made = {p.name for p in make_report([runs["tracking"], runs["plant"]], tmp_path, t1=5.0)}
    assert {"icp_overlay_track_short_vs_plant_long_t0-5s.png",
            "fig3_tracking_track_short_t0-5s.png"} <= made
    with h5py.File(runs["tracking"], "r") as a, h5py.File(runs["plant"], "r") as b:
        fig = draw_icp_overlay([("track", a), ("plant", b)], 1.0, 4.0)
        icp_b = b["traces"]["Phantom.icp"][:]
        tb = b["traces"]["time"][:]
        fig_long = draw_icp_overlay([("track", a), ("plant", b)])  # 0 .. 100 s: envelopes
    top = fig.axes[0]
    assert top.get_ylabel() == "ICP [mmHg]"
    assert [t.get_text() for t in top.get_legend().get_texts()] == ["track", "plant"]
    sel = (tb >= 1.0) & (tb <= 4.0)
    np.testing.assert_array_equal(top.lines[1].get_ydata(), icp_b[sel])
    assert fig.axes[-1].get_xlim() == (1.0, 4.0)
    assert all(_drawn_points(ax) < 2000 for ax in fig_long.axes)  # 100 s of 1 ms samples
    _close(fig)
    _close(fig_long)


def _write_batch_csv(folder: Path, runs: dict) -> list[dict]:
    """batch.csv as `icpwb batch` writes it: swept columns, then BATCH_COLUMNS; values from
    each run's summary.json."""
    rows = []
    for key, run in runs.items():
        if not (isinstance(key, tuple) and key[0] == "sweep"):
            continue
        s = json.loads((run.parent / "summary.json").read_text())
        cv = s["constraint_violations"]
        rows.append({HR: key[1], POSITION: key[2], "label": run.parent.name,
                     "status": s["status"], "stop_reason": "duration",
                     "icp_mean_mmHg": s["icp"]["beat_mean_mmHg"],
                     "icp_p2p_mmHg": s["icp"]["beat_p2p_mmHg"], "amplification": "",
                     "max_mean_increase_pct": "", "nrmse_pct": "",
                     "violations": sum(v for v in cv.values() if v is not None),
                     "realtime_factor": s["real_time_factor"], "run_file": str(run)})
    with (folder / "batch.csv").open("w", newline="") as stream:
        writer = csv.DictWriter(stream, [HR, POSITION, *BATCH_COLUMNS])
        writer.writeheader()
        writer.writerows(rows)
    return rows


def test_batch_report_plots_metrics_against_the_swept_columns(runs):
    folder = runs[("sweep", 60, 0.63)].parent.parent
    rows = _write_batch_csv(folder, runs)
    batch = read_batch(folder)
    assert batch.swept == [HR, POSITION] and len(batch.rows) == 4
    fig = draw_batch(batch)
    grid = np.array(fig.axes).reshape(-1, 2)
    # metrics with values: mean ICP, peak-to-peak, violations, real-time factor
    assert [ax.get_ylabel() for ax in grid[:, 0]] == [
        "mean ICP [mmHg]", "peak-to-peak ICP [mmHg]", "constraint violations", "real-time factor"]
    assert [ax.get_xlabel() for ax in grid[-1]] == [HR, POSITION]
    # mean ICP against heart rate: one line per balloon position, the summaries' values
    for line in grid[0, 0].lines:
        name, value = line.get_label().split("=")
        assert name == "position"  # the legend: the other swept column's last part
        pos = float(value)
        want = sorted((r[HR], r["icp_mean_mmHg"]) for r in rows if r[POSITION] == pos)
        np.testing.assert_allclose(np.column_stack([line.get_xdata(), line.get_ydata()]), want)
    assert len(grid[0, 0].lines) == 2
    _close(fig)
    made = make_report(folder)
    stem = "batch_metrics_vs_plant.fmus.Phantom.parameters.heart_rate_plant.inputs.Balloon.position"
    assert {p.name for p in made} == {f"{stem}.png", f"{stem}.pdf"}
    assert all(p.parent == folder / "report" and p.stat().st_size > 0 for p in made)


def test_a_folder_without_batch_csv_is_one_line_error(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 1
    assert capsys.readouterr().err.strip() == (
        f"icpwb: error: {tmp_path}: no batch.csv (a batch output folder has one)")
