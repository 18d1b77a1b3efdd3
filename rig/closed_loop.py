"""Controllers that compute the command each tick.

The paper's closed loop (section 6): the reference starts at +R; when the
measured hub angle exceeds +R the reference becomes -R; when it falls below -R
the reference becomes +R again. The command is Kp (reference - angle). Open loop
and replay are controllers too, so the loop has one shape for all three.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from rig.errors import ConfigError
from rig.signals import Excitation


class Controller(Protocol):
    mode: str

    def command(self, tick: int, hub_angle_v: float) -> tuple[float, float]:
        """``(command_v, reference_v)`` for this tick, before safety."""
        ...


class BangBangReference:
    """The paper's switching reference: +R until angle > +R, then -R until angle < -R."""

    def __init__(self, magnitude_v: float = 3.0) -> None:
        if not (math.isfinite(magnitude_v) and magnitude_v > 0):
            raise ConfigError(f"the reference magnitude must be a positive number of volts, "
                              f"not {magnitude_v}")
        self.magnitude_v = float(magnitude_v)
        self.value = self.magnitude_v

    def update(self, hub_angle_v: float) -> float:
        if self.value > 0 and hub_angle_v > self.magnitude_v:
            self.value = -self.magnitude_v
        elif self.value < 0 and hub_angle_v < -self.magnitude_v:
            self.value = self.magnitude_v
        return self.value


class ClosedLoop:
    """Proportional feedback on the hub angle to the bang-bang reference."""

    mode = "closed-loop"

    def __init__(self, gain: float, reference_v: float = 3.0) -> None:
        if not (math.isfinite(gain) and gain > 0):
            raise ConfigError(f"the proportional gain must be a positive number, not {gain}")
        self.gain = float(gain)
        self.reference = BangBangReference(reference_v)

    def command(self, tick: int, hub_angle_v: float) -> tuple[float, float]:
        ref = self.reference.update(hub_angle_v)
        return self.gain * (ref - hub_angle_v), ref


class OpenLoop:
    """An excitation signal, independent of the measurements."""

    mode = "open-loop"

    def __init__(self, excitation: Excitation) -> None:
        self.excitation = excitation

    def command(self, tick: int, hub_angle_v: float) -> tuple[float, float]:
        return self.excitation.value(tick), math.nan


class CommandSequence:
    """Re-send a recorded command sequence (open-loop replay, repeat experiments)."""

    mode = "open-loop"

    def __init__(self, commands: np.ndarray) -> None:
        self.commands = np.asarray(commands, dtype=float)

    def command(self, tick: int, hub_angle_v: float) -> tuple[float, float]:
        if tick < self.commands.size:
            return float(self.commands[tick]), math.nan
        return 0.0, math.nan
