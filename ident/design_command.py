"""``ident design MODEL.json --out CTRL.json``: an LQG controller from a model file.

The parser lives here (``add_parser``) beside the command so that the design's many
weights stay out of ``ident.cli``; :mod:`ident.design` does the math and
``rig.recording.controller_file`` owns the file (``docs/controller-file.md``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

from typing import TYPE_CHECKING

from .choices import (ANGLE, DEFAULT_ANGLE_NOISE, DEFAULT_OTHER_NOISE, DEFAULT_PROCESS_NOISE,
                      DEFAULT_Q_ANGLE, DEFAULT_Q_INTEGRAL, DEFAULT_Q_STRAIN, DEFAULT_R_EFFORT,
                      DEFAULT_INTEGRAL_LEAK_S, DEFAULT_ROLLOFF_HZ, DEFAULT_STATE_NOISE, STRAINS,
                      TRACKING)
from .errors import IdentError

if TYPE_CHECKING:  # the design itself imports numpy and python-control: when a command runs
    from .design import Design

#: the estimator's default measurement noise (V, standard deviation): the potentiometer is
#: trusted most (a few LSB of the 12-bit converter), the other channels less
DEFAULT_NOISE = {ANGLE: DEFAULT_ANGLE_NOISE}
OTHER_NOISE = DEFAULT_OTHER_NOISE


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("design", help="an LQG controller (tracking + vibration damping) from "
                                      "a model file, as a flexrig.controller/1 file",
                       description="Design an observer-based (LQG) controller from a model "
                                   "file with python-control (dlqr, dlqe): the hub angle "
                                   "follows a reference, the strains' vibration is damped. "
                                   "Refuses a design whose predicted closed loop is unstable.")
    p.add_argument("model", metavar="MODEL.json")
    p.add_argument("--out", required=True, metavar="CTRL.json", help="the controller file")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    g = p.add_argument_group("regulator weights (per V^2)")
    g.add_argument("--q-angle", type=float, default=DEFAULT_Q_ANGLE,
                   help=f"hub-angle error (default {DEFAULT_Q_ANGLE:g})")
    g.add_argument("--q-speed", type=float, default=0.0, help="motor speed (default 0)")
    g.add_argument("--q-strain", type=float, default=DEFAULT_Q_STRAIN,
                   help=f"each strain: the vibration (default {DEFAULT_Q_STRAIN:g})")
    g.add_argument("--r-effort", type=float, default=DEFAULT_R_EFFORT,
                   help=f"command (default {DEFAULT_R_EFFORT:g})")
    g.add_argument("--q-integral", type=float, default=DEFAULT_Q_INTEGRAL,
                   help=f"integral of the angle error, per V^2 s^2 (default "
                        f"{DEFAULT_Q_INTEGRAL:g}; integral tracking)")
    g.add_argument("--integral-leak", type=float, default=DEFAULT_INTEGRAL_LEAK_S, metavar="S",
                   help=f"time constant of a leak on the integral, s (default "
                        f"{DEFAULT_INTEGRAL_LEAK_S or 0:g}; 0: a pure integrator): keeps the "
                        f"integral from hunting through the gear's friction and backlash "
                        f"(with the hub stuck off the reference the leaky integral settles "
                        f"instead of ramping the command until the friction breaks away)")
    g.add_argument("--rolloff", type=float, default=DEFAULT_ROLLOFF_HZ, metavar="HZ",
                   help=f"corner of the command's first-order roll-off, Hz (default "
                        f"{DEFAULT_ROLLOFF_HZ:g}; 0: none): keeps the controller off the "
                        f"bending modes the model lacks")
    g = p.add_argument_group("estimator")
    g.add_argument("--process-noise", type=float, default=DEFAULT_PROCESS_NOISE,
                   help=f"disturbance entering with the command, V (default "
                        f"{DEFAULT_PROCESS_NOISE:g})")
    g.add_argument("--state-noise", type=float, default=DEFAULT_STATE_NOISE,
                   help=f"white disturbance on every state of the model, V at the outputs "
                        f"(default {DEFAULT_STATE_NOISE:g}; 0: none): model uncertainty, so "
                        f"the estimate of a mode the command hardly drives follows the "
                        f"measurements")
    g.add_argument("--estimator-noise", default=None, metavar="V|NAME=V,...",
                   help=f"measurement noise, V: one number for every output, or per output "
                        f"(default {ANGLE}={DEFAULT_NOISE[ANGLE]:g}, others {OTHER_NOISE:g})")
    g.add_argument("--outputs", default=None, metavar="NAMES",
                   help="the outputs the estimator reads, comma-separated (default: all)")
    p.add_argument("--tracking", choices=TRACKING, default="integral",
                   help="integral action on the angle error (default) or reference "
                        "feed-forward only")
    p.add_argument("--measure", type=float, default=0.2, metavar="S",
                   help="seconds at 0 V at the start of a run to measure the offsets of the "
                        "outputs other than the hub angle (default 0.2)")
    p.add_argument("--json", action="store_true", help="print the design summary as JSON")
    p.set_defaults(func=cmd_design)
    return p


def _noise(text: str | None, outputs: tuple[str, ...]) -> dict[str, float]:
    from .design import DesignError

    if text is None:
        return {s: DEFAULT_NOISE.get(s, OTHER_NOISE) for s in outputs}
    try:
        one = float(text)
    except ValueError:
        pass
    else:
        return {s: one for s in outputs}
    out = {s: DEFAULT_NOISE.get(s, OTHER_NOISE) for s in outputs}
    for part in text.split(","):
        name, sep, value = part.partition("=")
        try:
            if not sep:
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            raise DesignError(f"--estimator-noise takes V or NAME=V,...; cannot read {part!r}"
                              ) from None
        if name.strip() not in outputs:
            raise DesignError(f"--estimator-noise names {name.strip()}, which is not an output "
                              f"of the model ({', '.join(outputs)})")
    return out


def _poles_text(design: Design) -> str:
    def rows(which: str) -> list[str]:
        out = []
        for r in design.pole_table(which):
            if r["freq_hz"] is None:
                out.append(f"real  |z| {r['abs']:.6f}")
            else:
                out.append(f"{r['freq_hz']:8.3f} Hz  zeta {r['zeta']:+.4f}  |z| {r['abs']:.6f}")
        return out

    ol, cl = rows("open_loop"), rows("closed_loop")
    lines = [f"{'open loop (model)':<42}  closed loop (predicted)"]
    for i in range(max(len(ol), len(cl))):
        lines.append(f"{ol[i] if i < len(ol) else '':<42}  {cl[i] if i < len(cl) else ''}")
    return "\n".join(lines)


def cmd_design(args: argparse.Namespace) -> int:
    from rig.recording.controller_file import save_controller

    from .design import DesignError, DesignWeights, controller_file
    from .model_file import load_model

    model_path, out = Path(args.model), Path(args.out)
    if out.exists() and out.resolve() == model_path.resolve():
        raise DesignError("--out must not be the model file (the input)")
    if out.exists() and not args.force:
        raise DesignError(f"{out} exists; give --force to overwrite it")
    try:
        model_bytes = model_path.read_bytes()
    except OSError:
        model_bytes = b""
    model = load_model(model_path)
    q = {ANGLE: args.q_angle, "motor_speed_v": args.q_speed}
    q.update({s: args.q_strain for s in STRAINS})
    q = {k: v for k, v in q.items() if k in model.outputs}
    outputs = ([s.strip() for s in args.outputs.split(",") if s.strip()]
               if args.outputs else None)
    used = tuple(outputs) if outputs else model.outputs
    weights = DesignWeights(q_outputs=q, r_effort=args.r_effort, q_integral=args.q_integral,
                            process_noise=args.process_noise, state_noise=args.state_noise,
                            estimator_noise=_noise(args.estimator_noise, used))
    from .design import design_lqg

    try:
        design = design_lqg(model, weights, tracking=args.tracking, outputs=outputs,
                            rolloff_hz=args.rolloff if args.rolloff else None,
                            integral_leak_s=args.integral_leak if args.integral_leak else None)
    except DesignError as exc:
        poles = getattr(exc, "design", None)
        if poles is not None and not args.json:
            print(_poles_text(poles), file=sys.stderr)
        raise DesignError(_flags(str(exc))) from None
    sha = hashlib.sha256(model_bytes).hexdigest()
    ctrl = controller_file(design, measure_s=args.measure,
                           source={"model": str(model_path), "model_sha256": sha,
                                   "model_order": model.n})
    try:
        digest = save_controller(ctrl, out)
    except ValueError as exc:
        raise IdentError(str(exc)) from None
    summary = {"controller": str(out), "sha256": digest, "model": str(model_path),
               "model_sha256": sha, "model_order": model.n, "order": int(design.Ac.shape[0]),
               "tracking": design.tracking, "rolloff_hz": design.rolloff_hz,
               "integral_leak_s": design.integral_leak_s,
               "inputs": list(design.inputs),
               "weights": weights.to_json(), "stable": design.stable,
               "poles": {w: design.pole_table(w) for w in ("open_loop", "closed_loop")}}
    if args.json:
        print(json.dumps(summary, indent=1, allow_nan=False))
        return 0
    print(_poles_text(design))
    worst = max(r["abs"] for r in design.pole_table("closed_loop"))
    print(f"controller of order {design.Ac.shape[0]} ({design.tracking} tracking, reads "
          f"{', '.join(design.inputs[1:])}); predicted closed loop stable (largest |z| "
          f"{worst:.6f}); written to {out}")
    return 0


#: library parameter -> the flag that sets it
FLAGS = {"r_effort": "--r-effort", "q_integral": "--q-integral",
         "process_noise": "--process-noise", "estimator_noise": "--estimator-noise",
         "state_noise": "--state-noise",
         "outputs": "--outputs", "tracking": "--tracking", "measure_s": "--measure",
         "rolloff_hz": "--rolloff", "integral_leak_s": "--integral-leak",
         "weights": "--q-angle/--q-speed/--q-strain"}


def _flags(text: str) -> str:
    for name, flag in FLAGS.items():
        text = text.replace(f"`{name}`", flag)
    return text
