"""Run files open in the netCDF/xarray ecosystem as they are, and compress losslessly."""
from __future__ import annotations

import warnings

import h5py
import numpy as np
import xarray as xr

from icpwb.cosim.results.recorder import Recorder
from icpwb.cosim.run.runner import run_scenario
from wbtest_scenarios import THREE_FMU, scenario


def _run(fmu_dir, tmp_path, name="eco"):
    s = run_scenario(scenario(THREE_FMU, tmp_path, name=name, duration=1.0, noise=1e-3), tmp_path / "runs")
    assert s["status"] == "complete", s["error"]
    return s["run_file"]


def test_xarray_opens_traces_and_controller_with_time_as_their_coordinate(fmu_dir, tmp_path):
    run = _run(fmu_dir, tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # phony dimensions warn: there must be none
        traces = xr.open_dataset(run, group="traces", engine="h5netcdf")
        ctl = xr.open_dataset(run, group="controller", engine="h5netcdf")
    with h5py.File(run, "r") as f:
        t = f["traces/time"][:]
        icp = f["traces/Phantom.icp"][:]
        t_ctl = f["controller/time"][:]
    assert list(traces.sizes) == ["time"] and traces.sizes["time"] == len(t) == 1001
    np.testing.assert_array_equal(traces.indexes["time"].to_numpy(), t)
    np.testing.assert_array_equal(traces["Phantom.icp"].to_numpy(), icp)
    assert traces["Phantom.icp"].attrs["units"] == "mmHg"
    assert traces["Motor.position"].attrs["units"] == "mm"
    assert list(ctl.sizes) == ["time"] and ctl.sizes["time"] == len(t_ctl)
    # a time window is a label selection
    window = traces["Phantom.icp"].sel(time=slice(0.25, 0.5))
    assert window.sizes["time"] == 251


def test_streams_are_compressed_and_read_back_bit_identical(tmp_path):
    rng = np.random.default_rng(3)
    block = rng.normal(size=(512, 3)).cumsum(axis=0)  # smooth-ish data, like traces
    files = {}
    for compress in (True, False):
        rec = Recorder(tmp_path / f"c{compress}.h5", {}, compress=compress)
        s = rec.stream("traces", [("time", "s"), ("a", "m"), ("b", "1")], block_rows=256)
        rec.start()
        for row in block:
            s.row()[:] = row
            if s.commit():
                s.write()
        s.write()
        rec.close("complete")
        files[compress] = tmp_path / f"c{compress}.h5"
    with h5py.File(files[True], "r") as a, h5py.File(files[False], "r") as b:
        for name in ("time", "a", "b"):
            assert a["traces"][name].compression == "gzip" and a["traces"][name].shuffle
            assert b["traces"][name].compression is None
            np.testing.assert_array_equal(a["traces"][name][:], block[:, ("time", "a", "b").index(name)])
            np.testing.assert_array_equal(b["traces"][name][:], a["traces"][name][:])
        stored = a["traces/a"].id.get_storage_size()
        assert stored < 0.9 * block[:, 1].nbytes, stored


def test_open_run_gives_time_indexed_views_of_a_real_run(fmu_dir, tmp_path):
    import icpwb

    run = _run(fmu_dir, tmp_path, name="views")
    with icpwb.open_run(run) as r, h5py.File(run, "r") as f:
        assert r.status == "complete" and r.info["seed"] == 1
        tr = r.traces
        np.testing.assert_array_equal(tr["Phantom.icp"].to_numpy(), f["traces/Phantom.icp"][:])
        np.testing.assert_array_equal(tr.indexes["time"].to_numpy(), f["traces/time"][:])
        assert tr["Phantom.icp"].attrs["units"] == "mmHg" and "unit" not in tr["Phantom.icp"].attrs
        assert r.controller.sizes["time"] == len(f["controller/time"])
        beats = r.beats
        assert beats.index.name == "start_s" and sorted(beats.columns) == ["amp", "mean", "p1_s", "p2_p1", "p2_s", "p2p"]
        np.testing.assert_array_equal(beats["mean"].to_numpy(), f["beats/mean"][:])
        assert beats.attrs["units"]["mean"] == "mmHg"
        assert r.summary["status"] == "complete"


def test_tables_keep_integer_counts_and_are_indexed_by_their_first_column(tmp_path):
    import icpwb

    rec = Recorder(tmp_path / "t.h5", {"started": "now"})
    rec.stream("traces", [("time", "s")], block_rows=64)
    table = rec.table("learning/iterations", [("iteration", "1", "i8"), ("J", "1"), ("settled", "1", "i8")])
    rec.start()
    table.extend([[0, 0.5, 1], [1, -0.25, 0]])
    try:
        table.append([2.5, 0.0, 1])
        raise AssertionError("a fractional count was written")
    except ValueError as exc:
        assert "table column 'iteration' holds counts" in str(exc)
    rec.close("complete")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ds = xr.open_dataset(tmp_path / "t.h5", group="learning/iterations", engine="h5netcdf")
    assert ds["iteration"].dtype == np.int64 and ds["settled"].dtype == np.int64
    assert ds["J"].dims == ("iteration",) and ds["J"].sel(iteration=1).item() == -0.25
    with icpwb.open_run(tmp_path / "t.h5") as r:
        df = r.learning("iterations")
        assert df.index.name == "iteration" and df.index.tolist() == [0, 1]
        assert df["settled"].tolist() == [1, 0] and r.learning_tables == ["iterations"]
