"""SIGKILL during a learning run keeps every iteration that had finished."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys

import numpy as np

from icpwb.cosim.results.recorder import open_run, run_info
from icpwb.cosim.config.scenario import SCENARIO_DIR
from fault_fmus import lines_within

CHILD = """
import sys
from icpwb.cosim.run.runner import run_scenario
from icpwb.cosim.config.scenario import load_scenario
loaded = load_scenario(sys.argv[1])
run_scenario(loaded, sys.argv[2], say=lambda text: print(text, file=sys.stderr, flush=True))
"""


def test_sigkill_during_learning_keeps_the_finished_iterations(fmu_dir, tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(SCENARIO_DIR / "modulation_90bpm.yaml"),
                             str(tmp_path)], stderr=subprocess.PIPE, text=True)
    printed = []
    try:
        for line in lines_within(proc.stderr, 240):
            m = re.match(r"iteration +(\d+)/\d+: delay ([0-9.]+) s, magnitude ([0-9.]+) mm", line)
            if m:
                printed.append((int(m.group(1)), float(m.group(2)), float(m.group(3))))
            if len(printed) == 3:
                break
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL and len(printed) == 3
    with open_run(tmp_path / "modulation_90bpm" / "run.h5") as f:
        assert run_info(f)["status"] == "running"  # killed: no end was written
        it = f["learning/iterations"]
        n = it["iteration"].shape[0]
        assert n >= 3  # every iteration printed was already in the file
        got = [(int(i), d, m) for i, d, m in zip(it["iteration"][:3], it["delay_s"][:3],
                                                  it["magnitude_mm"][:3])]
    for (i, d, m), (gi, gd, gm) in zip(printed, got):
        assert i == gi and abs(d - gd) < 5e-4 and abs(m - gm) < 5e-4
    assert np.all(np.isfinite(np.array(got, dtype=float)))
