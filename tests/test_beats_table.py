"""The run file's /beats table: every column, written when a run fails as when it completes."""
from __future__ import annotations

import numpy as np
import pytest

from icpwb.cosim.results.beats import COLUMNS
from icpwb.cosim.results.recorder import open_run, run_info
from icpwb.cosim.run.runner import RunFailed, run_scenario
from wbtest_scenarios import THREE_FMU, scenario


def test_a_failed_run_keeps_its_beats_with_every_column(fmu_dir, tmp_path):
    """The controller raises after 6 s of a 12 s run at 60 BPM: /beats holds the beats
    recorded until then, each column as long as the others. AMP is at most 2/pi of the
    peak-to-peak (the bound a square wave reaches), and the phantom's waves are inside
    the beat, P1 before P2."""
    loaded = scenario(THREE_FMU.replace("wbtest_controllers:Hold", "wbtest_controllers:Raising")
                      .replace("options: {{target_mm: 1.2}}", "options: {{after_ticks: 600}}"),
                      tmp_path, name="raising", duration=12.0)
    with pytest.raises(RunFailed):
        run_scenario(loaded, tmp_path)
    with open_run(tmp_path / "raising" / "run.h5") as f:
        assert run_info(f)["status"] == "failed"
        b = {name: f["beats"][name][:] for name, _ in COLUMNS}
        assert {name: f["beats"][name].attrs["unit"] for name, _ in COLUMNS} == dict(COLUMNS)
        t_end = float(f["traces/time"][-1])
    n = b["start_s"].size
    assert 4 <= n <= 6 and t_end < 7.0 and all(v.size == n for v in b.values())
    assert np.all(b["amp"] > 0) and np.all(b["amp"] <= 2 / np.pi * b["p2p"])
    found = np.isfinite(b["p2_p1"])
    assert found.any()
    assert np.all((0 < b["p1_s"][found]) & (b["p1_s"][found] < b["p2_s"][found]) & (b["p2_s"][found] < 1.0))
