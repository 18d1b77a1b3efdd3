"""``rig sim modes [--json]``: the simulator's linearised modal table."""

from __future__ import annotations

from typing import Any

from sim_backend.linear import clamped_hub_frequencies, modal_table
from sim_backend.params import SimParams


def modes_json(params: SimParams, dt: float = 1.0 / 300.0) -> dict[str, Any]:
    """``{"dt", "linear": true, "modes": [...], "clamped_hub_hz": [...]}``.

    ``modes`` is :func:`sim_backend.linear.modal_table` of the linear model (the
    non-ideal parts have no linearisation, so the table is the same whatever the
    switches say); ``clamped_hub_hz`` the arm's frequencies with the hub held.
    """
    return {
        "dt": float(dt),
        "linear": True,
        "modes": modal_table(params, dt),
        "clamped_hub_hz": [float(f) for f in clamped_hub_frequencies(params)],
    }


def format_modes(params: SimParams, dt: float = 1.0 / 300.0) -> str:
    """A readable table of :func:`modes_json`."""
    data = modes_json(params, dt)
    lines = [f"simulated rig, linearised, dt = {dt:.6g} s ({1.0 / dt:g} Hz)",
             f"{'mode':>6}  {'kind':<8} {'f (Hz)':>9} {'zeta':>8} {'|lambda|':>10}  "
             f"{'lambda':>24}"]
    for m in data["modes"]:
        f = "-" if m["freq_hz"] is None else f"{m['freq_hz']:.3f}"
        z = "-" if m["zeta"] is None else f"{m['zeta']:.4f}"
        lam = f"{m['lambda_re']:.6f} {m['lambda_im']:+.6f}j"
        extra = ""
        if m["freq_hz"] is None and m.get("time_constant_s"):
            extra = f"  (tau {m['time_constant_s']:.4g} s)"
        elif m["kind"] == "rigid":
            extra = "  (integrator)"
        lines.append(f"{m['label']:>6}  {m['kind']:<8} {f:>9} {z:>8} {m['abs']:>10.6f}  "
                     f"{lam:>24}{extra}")
    clamped = ", ".join(f"{f:.2f}" for f in data["clamped_hub_hz"])
    lines.append(f"clamped-hub bending frequencies: {clamped} Hz")
    return "\n".join(lines)
