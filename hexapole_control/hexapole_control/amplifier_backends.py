"""Where the coil currents go after the safety layer: dry run or an NI DAQ driving the amplifiers.

Pure (no rclpy). The simulator backend is not here: in simulation the output
node's /hexapole/coil_currents/applied topic is what the simulated amplifiers
drive. Every backend refuses a misconfiguration at construction with the
reason (ValueError, which makes a node exit with status 2), and none falls
back to the simulator.

Volts on channel j: v_j = I_j / amperes_per_volt_j + offset_v_j (the amplifier
in current mode gives amperes_per_volt_j amperes per input volt).
"""

from __future__ import annotations

import importlib
from collections import deque
from dataclasses import dataclass
from typing import Callable, Mapping, Protocol

import numpy as np

from .output_safety import N_COILS

SIM, DRY_RUN, NIDAQMX = "sim", "dry_run", "nidaqmx"
BACKENDS = (SIM, DRY_RUN, NIDAQMX)


class BackendUnavailable(ValueError):
    """A backend cannot start (package, driver or device missing); the message says which."""


class CurrentOutputBackend(Protocol):
    def apply(self, currents_a: np.ndarray) -> None:
        """Drive the six coils with these currents (amperes, already within the limit)."""

    def close(self) -> None:
        """Leave the coils at zero current and release the hardware."""


def _six_finite(name: str, values) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.shape != (N_COILS,):
        raise ValueError(f"{name} needs {N_COILS} channels, got {array.size}: {list(np.ravel(array))}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array.tolist()}")
    return array


def _positive(name: str, value: float) -> float:
    if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be finite and positive, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class DaqScaling:
    """Amperes to DAQ volts per channel, checked against the DAQ range and the amplifier rating."""

    amperes_per_volt: tuple  # (6,) A/V of each amplifier input; negative for an inverting channel
    offset_v: tuple  # (6,) volts at zero current
    daq_range_v: float  # the DAQ outputs within +-this, V
    amplifier_rating_a: float  # the amplifiers' rated current, A
    current_limit_a: float  # the output node's limit, A (<= the rating)

    def __post_init__(self) -> None:
        gain = _six_finite("amperes_per_volt", self.amperes_per_volt)
        offset = _six_finite("offset_v", self.offset_v)
        if np.any(gain == 0):
            raise ValueError(f"amperes_per_volt must be non-zero on every channel, got {gain.tolist()}")
        daq_range = _positive("daq_range_v", self.daq_range_v)
        rating = _positive("amplifier_rating_a", self.amplifier_rating_a)
        limit = _positive("current_limit_a", self.current_limit_a)
        if limit > rating:
            raise ValueError(f"current_limit_a {limit} A is above the amplifier rating {rating} A")
        extremes = np.stack([limit / gain + offset, -limit / gain + offset])
        if np.any(np.abs(extremes) > daq_range):
            worst = int(np.argmax(np.abs(extremes).max(axis=0)))
            raise ValueError(
                f"channel {worst}: +-{limit} A needs {np.round(extremes[:, worst], 6).tolist()} V, outside the DAQ range +-{daq_range} V "
                f"(amperes_per_volt {gain[worst]}, offset_v {offset[worst]})")
        object.__setattr__(self, "_gain", gain)
        object.__setattr__(self, "_offset", offset)

    def to_volts(self, currents_a) -> np.ndarray:
        """Volts (6,) for currents (6,) within +-current_limit_a; anything else is a ValueError."""
        currents = _six_finite("currents_a", currents_a)
        if np.any(np.abs(currents) > self.current_limit_a):
            raise ValueError(f"currents {currents.tolist()} A exceed the limit +-{self.current_limit_a} A")
        return currents / self._gain + self._offset

    def zero_current_v(self) -> np.ndarray:
        return self.to_volts(np.zeros(N_COILS))


class DryRunBackend:
    """Records (and optionally logs) what it would apply; with a scaling, also the volts."""

    def __init__(self, scaling: DaqScaling | None = None, log: Callable[[str], None] | None = None,
                 history_length: int = 1000) -> None:
        self.scaling, self.log = scaling, log
        self.applied_a: deque[np.ndarray] = deque(maxlen=history_length)
        self.volts_v: deque[np.ndarray] = deque(maxlen=history_length)
        self.closed = False

    def apply(self, currents_a: np.ndarray) -> None:
        text = self._record(currents_a)
        if self.log is not None:
            self.log(text)

    def _record(self, currents_a) -> str:
        currents = _six_finite("currents_a", currents_a)
        self.applied_a.append(currents.copy())
        text = f"dry run: would apply {np.round(currents, 6).tolist()} A"
        if self.scaling is not None:
            volts = self.scaling.to_volts(currents)
            self.volts_v.append(volts)
            text += f" = {np.round(volts, 6).tolist()} V"
        return text

    def close(self) -> None:
        """Record the final zero current (not logged: at shutdown the logger may be gone)."""
        self._record(np.zeros(N_COILS))
        self.closed = True


def _import_nidaqmx():
    try:
        return importlib.import_module("nidaqmx")
    except ImportError as error:
        raise BackendUnavailable(
            f"backend 'nidaqmx': the Python package nidaqmx is not installed ({error}); install it "
            "(pip install nidaqmx) and the NI-DAQmx driver, or use backend 'dry_run' or 'sim'") from error


class NidaqmxBackend:
    """Six analogue outputs of an NI DAQ (one on-demand sample per apply), through nidaqmx."""

    def __init__(self, device: str, channels: str, scaling: DaqScaling) -> None:
        nidaqmx = _import_nidaqmx()
        self.scaling = scaling
        self.physical_channels = f"{device}/{channels}"
        try:
            devices = list(nidaqmx.system.System.local().devices.device_names)
        except Exception as error:  # DaqNotFoundError (no driver), DaqNotSupportedError, DaqError
            raise BackendUnavailable(
                f"backend 'nidaqmx': the NI-DAQmx driver is not usable ({type(error).__name__}: {error}); "
                "install NI-DAQmx for this system") from error
        if device not in devices:
            raise BackendUnavailable(f"backend 'nidaqmx': device {device!r} not found; devices present: {devices}")
        self.task = nidaqmx.Task()
        try:
            self.task.ao_channels.add_ao_voltage_chan(self.physical_channels, min_val=-scaling.daq_range_v, max_val=scaling.daq_range_v)
            if self.task.number_of_channels != N_COILS:
                raise BackendUnavailable(f"backend 'nidaqmx': {self.physical_channels!r} gives {self.task.number_of_channels} channels, need {N_COILS}")
            self.task.write(scaling.zero_current_v().tolist(), auto_start=True)
        except BackendUnavailable:
            self.task.close()
            raise
        except Exception as error:  # DaqError: channel names, range not supported by the device, ...
            self.task.close()
            raise BackendUnavailable(f"backend 'nidaqmx': cannot set up {self.physical_channels!r} ({type(error).__name__}: {error})") from error

    def apply(self, currents_a: np.ndarray) -> None:
        self.task.write(self.scaling.to_volts(currents_a).tolist(), auto_start=True)

    def close(self) -> None:
        try:
            self.task.write(self.scaling.zero_current_v().tolist(), auto_start=True)
        finally:
            self.task.close()


def make_backend(params: Mapping, log: Callable[[str], None] | None = None) -> CurrentOutputBackend | None:
    """The backend the output node's parameters name; None for 'sim' (the applied topic is the output)."""
    kind = params["backend"]
    if kind not in BACKENDS:
        raise ValueError(f"backend {kind!r} is not available; known: {BACKENDS}")
    if kind == SIM:
        return None
    scaling = DaqScaling(tuple(params["amperes_per_volt"]), tuple(params["offset_v"]), params["daq_range_v"],
                         params["amplifier_rating_a"], params["current_limit_a"])
    if kind == DRY_RUN:
        return DryRunBackend(scaling, log)
    return NidaqmxBackend(params["device"], params["channels"], scaling)
