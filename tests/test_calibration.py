"""Phantom calibration: resting ICP and what balloon pulses can do to it."""
from __future__ import annotations

import pytest
from fmpy import read_model_description

from icpwb.control.reference import PulseShape
from icpwb.cosim.step.baseline import beat_stats, parked_plant, triggered


def start_value(fmu, name: str) -> float:
    """The start value of a variable as the FMU's modelDescription.xml declares it."""
    return float(next(v.start for v in read_model_description(str(fmu)).modelVariables
                      if v.name == name))


def stats(fmu_dir, hr, phantom, shape=None, duration=10.0):
    t_first = start_value(fmu_dir / f"{phantom}.fmu", "first_beat") * 60.0 / hr  # first R peak [s]
    pos = triggered(shape, t_first, hr) if shape else None
    res = parked_plant(fmu_dir, hr, duration=duration, phantom=phantom, balloon_position=pos)
    return beat_stats(res["time"], res["Phantom.icp"], hr, t_first, skip_s=4.0), res


@pytest.mark.parametrize("phantom", ["Phantom", "PhantomStiff"])
@pytest.mark.parametrize("hr", [60.0, 90.0, 120.0])
def test_resting_icp_is_calibrated(fmu_dir, phantom, hr):
    s, res = stats(fmu_dir, hr, phantom)
    assert s.mean_mmHg == pytest.approx(15.0, abs=0.3)
    assert s.p2p_mmHg == pytest.approx(1.0, abs=0.1)
    assert res["Phantom.ecg"].max() == pytest.approx(1.0, abs=0.05)  # R wave, 1 mV


@pytest.mark.parametrize("hr", [60.0, 90.0])
def test_a_pulse_near_the_papers_optimum_doubles_the_amplitude(fmu_dir, hr):
    """Paper: optimum near 0.06 s / 1.0 mm (with its trigger latency); ideal trigger here."""
    rest, _ = stats(fmu_dir, hr, "Phantom")
    best = None
    for delay in (0.04, 0.06, 0.08, 0.10):
        for mag in (0.9, 1.0, 1.1):
            s, res = stats(fmu_dir, hr, "Phantom", PulseShape(delay_s=delay, magnitude_mm=mag))
            amp = s.p2p_mmHg / rest.p2p_mmHg
            rise = 100 * (s.mean_mmHg - rest.mean_mmHg) / rest.mean_mmHg
            if abs(amp - 2.0) <= 0.1 and rise <= 1.5 and (best is None or abs(amp - 2) < best[0]):
                best = (abs(amp - 2.0), delay, mag, amp, rise)
            assert res["Balloon.volume"].max() < 2.5  # never beyond the balloon's capacity
    assert best is not None, "no pulse in the grid doubled the amplitude with <= 1.5 % mean rise"


def test_amplification_grows_with_magnitude_and_depends_on_delay(fmu_dir):
    rest, _ = stats(fmu_dir, 60.0, "Phantom")
    amps = {(d, m): stats(fmu_dir, 60.0, "Phantom", PulseShape(delay_s=d, magnitude_mm=m))[0].p2p_mmHg
            / rest.p2p_mmHg for d in (0.0, 0.1) for m in (0.4, 0.8, 1.2)}
    for d in (0.0, 0.1):
        assert amps[(d, 0.4)] < amps[(d, 0.8)] < amps[(d, 1.2)]
    assert amps[(0.1, 1.2)] > amps[(0.0, 1.2)] + 0.3  # timing matters: learnable


def test_stiff_phantom_doubles_with_a_smaller_pulse(fmu_dir):
    rest, _ = stats(fmu_dir, 90.0, "PhantomStiff")
    s, _ = stats(fmu_dir, 90.0, "PhantomStiff", PulseShape(delay_s=0.06, magnitude_mm=0.4))
    amp = s.p2p_mmHg / rest.p2p_mmHg
    assert 1.7 < amp < 2.6  # the same 0.4 mm pulse gives ~1.4x in the compliant phantom
