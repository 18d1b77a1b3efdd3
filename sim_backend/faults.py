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

from rig.errors import ConfigError
from rig.faults import KINDS
from rig.faults import FaultRequest as FaultSpec
from rig.faults import parse_inject as parse_fault

__all__ = ["KINDS", "FaultSpec", "as_fault", "parse_fault"]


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
