"""The per-tick fast paths give what the plain computation gives: the recorder's held
dataset extents, the tabulated wrapped reference preview."""
from __future__ import annotations

import numpy as np
import pytest

from icpwb.control.reference import PulseShape
from icpwb.control.tracking import PulseReference
from icpwb.cosim.results.recorder import OutputError, Recorder, open_run


def test_held_extents_append_where_hdf5_says_the_data_ends(tmp_path):
    """Full blocks (one chunk each), a partial block, one-row table appends and a refused
    integer row: every dataset ends up with exactly the rows written, in order."""
    rec = Recorder(tmp_path / "run.h5", {})
    traces = rec.stream("traces", [("time", "s"), ("x", "1"), ("n", "1", "i4")], block_rows=64)
    table = rec.table("beats", [("k", "1", "i8"), ("v", "mm")])
    rec.start()
    for k in range(64 * 3 + 5):  # three full blocks, then five rows
        traces.row()[:] = (k * 1e-3, k * 0.5, k)
        if traces.commit():
            traces.write()
    for k in range(7):
        table.append([k, k / 4])
    with pytest.raises(OutputError, match="cannot be recorded exactly"):
        table.extend([[2.0**60, 1.0]])  # refused before anything is written
    table.append([7, 7 / 4])
    rec.close("complete")
    with open_run(tmp_path / "run.h5") as f:
        n = 64 * 3 + 5
        np.testing.assert_array_equal(f["traces/time"][:], np.arange(n) * 1e-3)
        np.testing.assert_array_equal(f["traces/x"][:], np.arange(n) * 0.5)
        assert f["traces/n"][:].tolist() == list(range(n)) and f["traces/n"].dtype == np.int32
        assert f["beats/k"][:].tolist() == list(range(8))
        np.testing.assert_array_equal(f["beats/v"][:], np.arange(8) / 4)


@pytest.mark.parametrize("stretch", [1.0, 0.8])
def test_wrapped_preview_is_the_pulse_at_the_wrapped_times(stretch):
    """Where the horizon passes one RR interval after the trigger, the preview is the pulse
    at (t - RR) there and at t before, divided by the stretch: computed here directly, for
    every phase up to far past a missed trigger, across two RR estimates and two shapes."""
    dt, N = 0.01, 15
    for shape in (PulseShape(), PulseShape(delay_s=0.03, magnitude_mm=1.7, neg_magnitude_mm=0.2)):
        ref = PulseReference(shape, dt, N)
        ref.stretch = stretch
        for rr in (0.66, 0.81):
            ref.qrs = type("RR", (), {"rr_s": rr})()
            for phase in [*range(0, 100), 250, 1000]:
                t = (phase + np.arange(1, N + 1)) * dt
                if t[-1] < rr:
                    continue
                want = shape.position(np.where(t >= rr, t - rr, t) / stretch)
                got = ref.preview(phase)
                assert got.tobytes() == want.tobytes(), (shape, rr, phase)
