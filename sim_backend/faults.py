"""Faults the simulated rig can inject (``--inject KIND@SECONDS``).

Each fault is active from its onset time on (sample time ``tick / rate``):

* ``read-error`` -- ``read()`` raises :class:`rig.errors.ReadError`;
* ``stuck-angle`` -- the hub-angle channel keeps the value it had at the onset;
* ``sensor-dropout`` -- the hub-angle channel reads NaN (a broken wire the loop
  must detect as a non-finite sample);
* ``late-ticks`` -- every tick is reported more than 1.5 periods late with one
  missed tick (the watchdog must trip);
* ``saturate`` -- the base strain channel sits at the ADC's +10 V rail;
* ``can-frame-loss`` -- the simulated CAN nodes stop sending their PDOs, and
  ``can-heartbeat-loss`` their heartbeats: both apply to the CAN backend only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rig.errors import ConfigError

KINDS = ("read-error", "stuck-angle", "sensor-dropout", "late-ticks", "saturate",
         "can-frame-loss", "can-heartbeat-loss")


@dataclass(frozen=True)
class FaultSpec:
    """One fault: what goes wrong and from when (seconds of sample time)."""

    kind: str
    at_s: float

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"unknown fault kind '{self.kind}': choose one of "
                              f"{', '.join(KINDS)}")
        if not (isinstance(self.at_s, (int, float)) and math.isfinite(self.at_s)
                and self.at_s >= 0):
            raise ConfigError(f"a fault's onset must be zero or more seconds, not {self.at_s!r}")

    def __str__(self) -> str:
        return f"{self.kind}@{self.at_s:g}"


def parse_fault(text: str) -> FaultSpec:
    """``"read-error@2"`` -> ``FaultSpec("read-error", 2.0)``.

    Raises :class:`rig.errors.ConfigError` for text without ``@``, an unknown
    kind, or a time that is not a finite number of seconds >= 0.
    """
    kind, sep, when = str(text).strip().partition("@")
    if not sep:
        raise ConfigError(f"a fault is written KIND@SECONDS (for example read-error@2), "
                          f"not '{text}'")
    kind = kind.strip()
    if kind not in KINDS:
        raise ConfigError(f"unknown fault kind '{kind}': choose one of {', '.join(KINDS)}")
    try:
        at = float(when)
    except ValueError:
        raise ConfigError(f"the time in the fault '{text}' must be a number of seconds") from None
    if not math.isfinite(at) or at < 0:
        raise ConfigError(f"the time in the fault '{text}' must be zero or more seconds")
    return FaultSpec(kind, at)


def as_fault(item: object) -> FaultSpec:
    """A :class:`FaultSpec` from a spec, a ``KIND@SECONDS`` string, or any object with
    ``kind`` and ``at_s`` attributes (such as ``rig.faults.FaultRequest``)."""
    if isinstance(item, FaultSpec):
        return item
    if isinstance(item, str):
        return parse_fault(item)
    kind, at = getattr(item, "kind", None), getattr(item, "at_s", None)
    if kind is None or at is None:
        raise ConfigError(f"not a fault: {item!r} (want KIND@SECONDS)")
    return FaultSpec(str(kind), float(at))
