"""``--inject KIND@SECONDS``: fault requests passed to the simulated backends."""

from __future__ import annotations

import math
from dataclasses import dataclass

from rig.errors import ConfigError

#: fault kinds the simulated backends understand (sim and the simulated CAN nodes)
KINDS = ("read-error", "stuck-angle", "sensor-dropout", "late-ticks", "saturate",
         "can-frame-loss", "can-heartbeat-loss")


@dataclass(frozen=True)
class FaultRequest:
    kind: str
    at_s: float


def parse_inject(text: str) -> FaultRequest:
    kind, sep, when = text.partition("@")
    if not sep:
        raise ConfigError(f"--inject wants KIND@SECONDS (for example read-error@2), not '{text}'")
    if kind not in KINDS:
        raise ConfigError(f"unknown fault kind '{kind}': choose one of {', '.join(KINDS)}")
    try:
        at = float(when)
    except ValueError:
        raise ConfigError(f"the time in --inject {text} must be a number of seconds") from None
    if not math.isfinite(at) or at < 0:
        raise ConfigError(f"the time in --inject {text} must be zero or more seconds")
    return FaultRequest(kind, at)
