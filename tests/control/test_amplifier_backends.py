"""Coil-current backends: DAQ scaling and its refusals, dry run, the nidaqmx backend against a fake nidaqmx."""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest
from hypothesis import given, strategies as st

from hexapole_control.amplifier_backends import (
    BackendUnavailable, DaqScaling, DryRunBackend, NidaqmxBackend, make_backend,
)

GAIN = (0.5, 0.25, -0.5, 1.0, 0.5, 0.5)  # A/V; channel 2 inverting
OFFSET = (0.0, 0.1, 0.0, -0.2, 0.0, 0.05)  # V


def scaling(**changes) -> DaqScaling:
    values = dict(amperes_per_volt=GAIN, offset_v=OFFSET, daq_range_v=10.0, amplifier_rating_a=2.0, current_limit_a=1.2)
    values.update(changes)
    return DaqScaling(**values)


def test_currents_to_volts():
    currents = np.array([1.2, -1.0, 0.5, 0.0, -0.25, 1e-3])
    expected = currents / np.array(GAIN) + np.array(OFFSET)  # v = I / (A/V) + offset
    np.testing.assert_allclose(scaling().to_volts(currents), expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(scaling().zero_current_v(), OFFSET, rtol=0, atol=0)


@pytest.mark.parametrize("changes, reason", [
    (dict(amperes_per_volt=(0.5,) * 5), "needs 6 channels, got 5"),
    (dict(offset_v=(0.0,) * 7), "needs 6 channels, got 7"),
    (dict(offset_v=(0.0, np.nan, 0.0, 0.0, 0.0, 0.0)), "offset_v must be finite"),
    (dict(amperes_per_volt=(0.5, 0.5, np.inf, 0.5, 0.5, 0.5)), "amperes_per_volt must be finite"),
    (dict(amperes_per_volt=(0.5, 0.5, 0.0, 0.5, 0.5, 0.5)), "non-zero"),
    (dict(daq_range_v=np.inf), "daq_range_v must be finite and positive"),
    (dict(daq_range_v=-10.0), "daq_range_v must be finite and positive"),
    (dict(amplifier_rating_a=np.nan), "amplifier_rating_a must be finite"),
    (dict(current_limit_a=2.5), "current_limit_a 2.5 A is above the amplifier rating 2.0 A"),
    (dict(amperes_per_volt=(0.5, 0.5, 0.5, 0.1, 0.5, 0.5)), "channel 3: +-1.2 A needs"),  # 12 V at the limit
    (dict(offset_v=(0.0, 0.0, 0.0, 0.0, 7.7, 0.0)), "channel 4"),  # 2.4 V + 7.7 V > 10 V
])
def test_misconfiguration_refused_with_reason(changes, reason):
    with pytest.raises(ValueError) as refused:
        scaling(**changes)
    assert reason in str(refused.value)


def test_volts_only_for_valid_currents():
    with pytest.raises(ValueError, match="exceed the limit"):
        scaling().to_volts([1.21, 0, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="finite"):
        scaling().to_volts([np.nan, 0, 0, 0, 0, 0])


finite = dict(allow_nan=False, allow_infinity=False)


@given(gain=st.lists(st.floats(0.05, 5.0, **finite) | st.floats(-5.0, -0.05, **finite), min_size=6, max_size=6),
       offset=st.lists(st.floats(-2.0, 2.0, **finite), min_size=6, max_size=6),
       fraction=st.lists(st.floats(-1.0, 1.0, **finite), min_size=6, max_size=6))
def test_accepted_scaling_keeps_every_current_within_the_daq_range(gain, offset, fraction):
    try:
        accepted = scaling(amperes_per_volt=tuple(gain), offset_v=tuple(offset))
    except ValueError:
        return  # refused: nothing to drive
    volts = accepted.to_volts(np.array(fraction) * accepted.current_limit_a)
    assert np.all(np.abs(volts) <= accepted.daq_range_v * (1 + 1e-12))  # linear, so the extremes bound it


def test_dry_run_records_logs_and_closes_at_zero():
    lines = []
    backend = DryRunBackend(scaling(), lines.append)
    backend.apply(np.array([1.0, 0, 0, 0, 0, -0.5]))
    assert len(backend.applied_a) == 1 and backend.applied_a[0][0] == 1.0
    np.testing.assert_allclose(backend.volts_v[0][[0, 5]], [2.0, -0.95], atol=1e-12)
    assert lines and "would apply" in lines[0] and "V" in lines[0]
    backend.close()
    assert backend.closed and np.all(backend.applied_a[-1] == 0) and len(lines) == 1


def test_make_backend_names():
    params = dict(backend="sim", amperes_per_volt=GAIN, offset_v=OFFSET, daq_range_v=10.0, amplifier_rating_a=2.0,
                  current_limit_a=1.2, device="Dev1", channels="ao0:5")
    assert make_backend(params) is None
    assert isinstance(make_backend(dict(params, backend="dry_run")), DryRunBackend)
    with pytest.raises(ValueError, match="not available"):
        make_backend(dict(params, backend="labjack"))
    with pytest.raises(ValueError, match="above the amplifier rating"):
        make_backend(dict(params, backend="dry_run", current_limit_a=3.0))


def test_missing_nidaqmx_package_is_named(monkeypatch):
    monkeypatch.setitem(sys.modules, "nidaqmx", None)  # what an absent package gives, installed or not
    with pytest.raises(BackendUnavailable) as refused:
        NidaqmxBackend("Dev1", "ao0:5", scaling())
    assert "nidaqmx is not installed" in str(refused.value) and "pip install nidaqmx" in str(refused.value)


class DaqNotFoundError(Exception):
    """As nidaqmx.errors.DaqNotFoundError: the NI-DAQmx library is missing."""


def fake_nidaqmx(devices=("Dev1",), channel_count=6, driver=True) -> types.ModuleType:
    """Just enough of nidaqmx: System.local().devices.device_names and an analogue-output Task."""
    module = types.ModuleType("nidaqmx")
    module.tasks = []

    def local():
        if not driver:
            raise DaqNotFoundError("Could not find an installation of NI-DAQmx.")
        return types.SimpleNamespace(devices=types.SimpleNamespace(device_names=list(devices)))

    class Task:
        def __init__(self):
            self.writes, self.closed, self.channels = [], False, None
            self.ao_channels = types.SimpleNamespace(add_ao_voltage_chan=self._add)
            module.tasks.append(self)

        def _add(self, physical_channel, min_val, max_val):
            self.channels, self.range_v = physical_channel, (min_val, max_val)

        @property
        def number_of_channels(self):
            return channel_count

        def write(self, data, auto_start):
            self.writes.append(list(data))

        def close(self):
            self.closed = True

    module.system = types.SimpleNamespace(System=types.SimpleNamespace(local=local))
    module.Task = Task
    return module


def test_nidaqmx_missing_driver_device_or_channels_refused(monkeypatch):
    for fake, reason in ((fake_nidaqmx(driver=False), "NI-DAQmx driver is not usable (DaqNotFoundError"),
                         (fake_nidaqmx(devices=("Dev2",)), "device 'Dev1' not found; devices present: ['Dev2']"),
                         (fake_nidaqmx(channel_count=4), "'Dev1/ao0:5' gives 4 channels, need 6")):
        monkeypatch.setitem(sys.modules, "nidaqmx", fake)
        with pytest.raises(BackendUnavailable) as refused:
            NidaqmxBackend("Dev1", "ao0:5", scaling())
        assert reason in str(refused.value)
        assert all(task.closed for task in fake.tasks)  # no task left open


def test_nidaqmx_writes_volts_and_leaves_zero_current(monkeypatch):
    fake = fake_nidaqmx()
    monkeypatch.setitem(sys.modules, "nidaqmx", fake)
    backend = NidaqmxBackend("Dev1", "ao0:5", scaling())
    task = fake.tasks[0]
    assert task.channels == "Dev1/ao0:5" and task.range_v == (-10.0, 10.0)
    np.testing.assert_allclose(task.writes[0], OFFSET, atol=0)  # starts at zero current
    currents = np.array([1.2, -1.2, 0.6, 0.0, 0.1, -0.1])
    backend.apply(currents)
    np.testing.assert_allclose(task.writes[1], currents / np.array(GAIN) + np.array(OFFSET), atol=1e-12)
    with pytest.raises(ValueError, match="exceed the limit"):
        backend.apply(np.full(6, 1.3))
    backend.close()
    np.testing.assert_allclose(task.writes[-1], OFFSET, atol=0)
    assert task.closed
