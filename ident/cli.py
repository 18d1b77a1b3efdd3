"""``ident``: the offline identifier's command line (SPEC section 10).

::

    ident fit FILE --order N [--block-rows Q] [--start S] [--duration S] [--no-preprocess]
              [--out MODEL.json] [--json]
    ident sweep FILE --orders 13-20 [--block-rows Q] [--start S] [--duration S] [--json]
    ident svd FILE [--block-rows Q] [--count 50] [--plot PNG] [--json]
    ident modes MODEL.json --data FILE [--stabilize] [--json]
    ident reduce MODEL.json --data FILE (--keep 1/2,7/8,9/10,13 | --by mrm|msv --order N)
              [--update B|C|none] [--stabilize] [--out MODEL.json] [--plot PNG] [--json]
    ident validate MODEL.json --data FILE [--start S] [--duration S] [--plot PNG] [--json]
    ident bode MODEL.json [MODEL.json ...] --plot PNG

``--json`` prints exactly one JSON object on standard output; messages go to
standard error. Bad input (a missing or corrupt file, NaNs, too few samples, an
impossible order, a constant input, an unknown mode label) ends with one sentence
on standard error and exit code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from . import report
from .data import Dataset, load_data
from .errors import IdentError, OrderError
from .fit import fit, sweep
from .model import Model, jsonable, load_model, save_model
from .orse import default_block_rows, singular_values
from .preprocess import PreprocessOptions, preprocess
from .reduce import parse_labels
from .workflow import mode_table, recorded_options, reduce_model, validate_model

#: records this long get a progress line on standard error
LONG_RECORD = 100_000


def parse_orders(text: str) -> list[int]:
    """``"13-20"``, ``"13,15,17"`` or a mix into a list of orders."""
    orders: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        try:
            bounds = [int(x) for x in part.split("-", 1)] if part else []
        except ValueError:
            raise OrderError(f"cannot read orders {text!r}; use e.g. 13-20 or 13,15,17") from None
        if len(bounds) == 2:
            if bounds[1] < bounds[0]:
                raise OrderError(f"order range {part} runs backwards")
            orders.extend(range(bounds[0], bounds[1] + 1))
        else:
            orders.extend(bounds)
    if not orders:
        raise OrderError("no orders given")
    bad = [n for n in orders if n < 1]
    if bad:
        raise OrderError(f"orders must be positive, got {bad[0]}")
    return orders


def _emit_json(obj: dict) -> None:
    print(json.dumps(jsonable(obj), allow_nan=False))


def _note(text: str) -> None:
    print(f"ident: {text}", file=sys.stderr)


def _data(path: str, start: float | None, duration: float | None) -> Dataset:
    data = load_data(path, start, duration)
    if data.note:
        _note(f"warning: {path} is incomplete ({data.note})")
    if data.samples >= LONG_RECORD:
        _note(f"{data.samples} samples ({data.duration:.1f} s) loaded")
    return data


def _options(args, data: Dataset) -> PreprocessOptions:
    if args.no_preprocess:
        return PreprocessOptions.off()
    opts = PreprocessOptions.for_outputs(
        data.outputs,
        lowpass=not args.no_filter,
        mode=args.filter_mode,
        cutoff_hz=args.cutoff,
        bias=not args.no_bias,
        zero_initial=not args.no_zero_initial,
        scale=not args.no_scale,
    )
    if args.no_zero_mean:
        opts = dataclasses.replace(opts, zero_mean=())
    if opts.lowpass and opts.cutoff_hz >= 0.5 / data.dt:
        _note(f"warning: the {opts.cutoff_hz:g} Hz low-pass is not below the Nyquist frequency "
              f"{0.5 / data.dt:g} Hz; filtering skipped")
        opts = dataclasses.replace(opts, lowpass=False)
    return opts


# -- commands -------------------------------------------------------------------------


def cmd_fit(args) -> int:
    data = _data(args.file, args.start, args.duration)
    res = fit(data.u, data.y, data.dt, args.order, args.block_rows,
              preprocess_options=_options(args, data), inputs=data.inputs,
              outputs=data.outputs, source=data.source())
    if args.out:
        save_model(res.model, args.out)
    if args.json:
        _emit_json(res.to_json())
    else:
        print(report.fit_text(res, data))
        if args.out:
            print(f"model written to {args.out}")
    return 0


def cmd_sweep(args) -> int:
    data = _data(args.file, args.start, args.duration)
    orders = parse_orders(args.orders)
    progress = None
    if data.samples >= LONG_RECORD:
        _note(f"fitting {len(orders)} orders")
        progress = lambda n: _note(f"order {n} done")  # noqa: E731
    results = sweep(data.u, data.y, data.dt, orders, args.block_rows,
                    preprocess_options=_options(args, data), inputs=data.inputs,
                    outputs=data.outputs, source=data.source(), progress=progress)
    if args.json:
        _emit_json({"rows": [res.to_json() for res in results]})
    else:
        print(report.sweep_text(results, data))
    return 0


def cmd_svd(args) -> int:
    if args.count < 1:
        raise IdentError(f"--count must be at least 1, got {args.count}")
    data = _data(args.file, args.start, args.duration)
    q = args.block_rows or default_block_rows(20)
    y = preprocess(data.u, data.y, data.dt, _options(args, data)).y
    values = singular_values(data.u, y, q, args.count)
    if args.plot:
        from .plots import plot_singular_values

        plot_singular_values(values, args.plot, args.count,
                             f"{Path(args.file).name}: first {args.count} singular values, q = {q}")
    if args.json:
        _emit_json({"block_rows": q, "samples": data.samples,
                    "singular_values": [float(v) for v in values[: args.count]]})
    else:
        print(report.svd_text(values[: args.count], q, data))
        if args.plot:
            print(f"plot written to {args.plot}")
    return 0


def _fit_window(model: Model, args) -> tuple[float | None, float | None]:
    """The window the model was fitted on, unless --start/--duration override it."""
    src = model.source
    start = args.start if args.start is not None else src.get("start")
    duration = args.duration if args.duration is not None else src.get("duration")
    if args.start is not None and args.duration is None:
        duration = None
    return start, duration


def cmd_modes(args) -> int:
    model = load_model(args.model)
    data = _data(args.data, *_fit_window(model, args))
    table = mode_table(model, data.u, stabilize=args.stabilize)
    if args.json:
        _emit_json(table.to_json())
    else:
        print(report.modes_text(table, model))
    return 0


def cmd_reduce(args) -> int:
    if (args.keep is None) == (args.by is None):
        raise IdentError("give either --keep LABELS or --by mrm|msv with --order N")
    if args.by is not None and args.order is None:
        raise OrderError("--by needs --order N (the reduced order)")
    model = load_model(args.model)
    data = _data(args.data, *_fit_window(model, args))
    keep = parse_labels(args.keep) if args.keep is not None else None
    red = reduce_model(model, data.u, data.y, keep=keep, by=args.by, order=args.order,
                       update=args.update, stabilize=args.stabilize)
    if args.out:
        save_model(red.model, args.out)
    if args.plot:
        from .plots import plot_outputs

        scales = red.scales
        plot_outputs(data.t, red.y / scales, [(f"{name} (n = {order})", v.y_hat / scales)
                                              for name, order, v in red.rows], args.plot,
                     names=model.outputs, title=f"{Path(args.data).name}: kept "
                                                f"{', '.join(red.kept)}")
    if args.json:
        _emit_json(red.to_json())
    else:
        print(report.reduce_text(red, model))
        if args.out:
            print(f"model written to {args.out}")
    return 0


def cmd_validate(args) -> int:
    model = load_model(args.model)
    data = _data(args.data, args.start, args.duration)
    options = PreprocessOptions.off() if args.no_preprocess else recorded_options(model)
    result, prep = validate_model(model, data.u, data.y, options=options)
    if args.plot:
        from .plots import plot_outputs

        src = model.source
        split = None
        if src.get("duration") and abs(float(src.get("start") or 0.0) - data.start) < data.dt:
            end = float(src.get("start") or 0.0) + float(src["duration"])
            split = end if data.start < end < data.start + data.duration else None
        plot_outputs(data.t, prep.volts, [(f"model (n = {model.n})", result.y_hat)], args.plot,
                     names=model.outputs, split=split, title=Path(args.data).name)
    if args.json:
        _emit_json(result.to_json())
    else:
        print(report.validate_text(result, model, data))
        if args.plot:
            print(f"plot written to {args.plot}")
    return 0


def cmd_bode(args) -> int:
    models = [(f"{Path(p).stem} (n = {m.n})", m) for p, m in
              ((p, load_model(p)) for p in args.models)]
    outputs = {m.outputs for _, m in models}
    if len(outputs) > 1:
        raise IdentError("the models have different outputs; plot them separately")
    from .plots import plot_bode

    plot_bode(models, args.plot)
    print(f"plot written to {args.plot}")
    return 0


# -- parser ----------------------------------------------------------------------------


def _window_args(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--start", type=float, default=None, metavar="S",
                   help=f"window start in seconds from the first sample ({what})")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="window length in seconds (default: to the end)")


def _prep_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("preprocessing (paper section 6; all on by default)")
    g.add_argument("--no-preprocess", action="store_true", help="turn every step off")
    g.add_argument("--no-filter", action="store_true", help="no 50 Hz Butterworth low-pass")
    g.add_argument("--filter-mode", choices=("zero-phase", "causal"), default="zero-phase",
                   help="forward-backward (default) or forward-only filtering")
    g.add_argument("--cutoff", type=float, default=50.0, metavar="HZ",
                   help="low-pass cut-off (default 50)")
    g.add_argument("--no-bias", action="store_true", help="keep the sensor offsets")
    g.add_argument("--no-zero-mean", action="store_true",
                   help="do not make the strain outputs zero mean")
    g.add_argument("--no-zero-initial", action="store_true", help="do not force y(1) = 0")
    g.add_argument("--no-scale", action="store_true",
                   help="do not scale the outputs to the input's peak")


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one sentence (with a pointer to --help), exit 2."""

    def error(self, message: str):
        self.exit(2, f"ident: {_sentence(message)} See '{self.prog} --help'.\n")


def build_parser() -> argparse.ArgumentParser:
    """The ``ident`` argument parser."""
    parser = _Parser(
        prog="ident",
        description="Offline identification of the flexible manipulator: ORSE, modal "
                    "ranking (MRM), reduction and least-squares updating.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("fit", help="identify a model of order N (ORSE)")
    p.add_argument("file", help="recording (.mcap) or .npz with u, y, dt")
    p.add_argument("--order", type=int, required=True, metavar="N")
    p.add_argument("--block-rows", type=int, default=None, metavar="Q",
                   help="Hankel block rows, greater than N (default 5N)")
    _window_args(p, "default 0")
    _prep_args(p)
    p.add_argument("--out", metavar="MODEL.json", help="write the model file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_fit)

    p = sub.add_parser("sweep", help="fit a range of orders (Tables 2-4)")
    p.add_argument("file")
    p.add_argument("--orders", required=True, metavar="LIST", help="e.g. 13-20 or 13,15,17")
    p.add_argument("--block-rows", type=int, default=None, metavar="Q",
                   help="one Q for every order (faster: one decomposition); default 5n per order")
    _window_args(p, "default 0")
    _prep_args(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("svd", help="singular values of YY'-YU'(UU')+UY' (Figure 4)")
    p.add_argument("file")
    p.add_argument("--block-rows", type=int, default=None, metavar="Q", help="default 100")
    p.add_argument("--count", type=int, default=50, metavar="N", help="how many (default 50)")
    p.add_argument("--plot", metavar="PNG")
    _window_args(p, "default 0")
    _prep_args(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_svd)

    p = sub.add_parser("modes", help="MRM and MSV of every mode (Tables 5, 7, 9)")
    p.add_argument("model", metavar="MODEL.json")
    p.add_argument("--data", required=True, metavar="FILE", help="the identification data")
    _window_args(p, "default: the model's fit window")
    p.add_argument("--stabilize", action="store_true",
                   help="set an unstable real eigenvalue to 1 and reflect unstable pairs first")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_modes)

    p = sub.add_parser("reduce", help="keep modes, update B or C (Tables 6, 8, 10)")
    p.add_argument("model", metavar="MODEL.json")
    p.add_argument("--data", required=True, metavar="FILE")
    p.add_argument("--keep", metavar="LABELS", help="e.g. 1/2,7/8,9/10,13")
    p.add_argument("--by", choices=("mrm", "msv"), help="rank the modes instead")
    p.add_argument("--order", type=int, metavar="N", help="reduced order for --by")
    p.add_argument("--update", choices=("B", "C", "none"), default="B",
                   help="least-squares update of the input (default) or output matrix")
    p.add_argument("--stabilize", action="store_true",
                   help="set an unstable real eigenvalue to 1 and reflect unstable pairs first")
    _window_args(p, "default: the model's fit window")
    p.add_argument("--out", metavar="MODEL.json")
    p.add_argument("--plot", metavar="PNG", help="measured against the three models (Figure 11)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_reduce)

    p = sub.add_parser("validate", help="prediction errors on data (projection, matching)")
    p.add_argument("model", metavar="MODEL.json")
    p.add_argument("--data", required=True, metavar="FILE")
    _window_args(p, "default 0; default duration: the whole file")
    p.add_argument("--no-preprocess", action="store_true",
                   help="compare with the raw data instead of the fit's preprocessing")
    p.add_argument("--plot", metavar="PNG", help="measured against simulated outputs")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("bode", help="frequency responses of models (Figure 12)")
    p.add_argument("models", nargs="+", metavar="MODEL.json")
    p.add_argument("--plot", required=True, metavar="PNG")
    p.set_defaults(func=cmd_bode)
    return parser


def _sentence(text: str) -> str:
    text = " ".join(str(text).split()).rstrip(".")
    path_first = any(c in text.split(" ", 1)[0] for c in "./\\")  # never change a file's name
    return ((text if path_first else text[:1].upper() + text[1:]) + ".") if text else "Failed."


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``ident``; returns the exit code (0 ok, 2 bad input)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, or a usage error argparse has already reported
        return exc.code if isinstance(exc.code, int) else 2
    try:
        return int(args.func(args))
    except IdentError as exc:
        print(f"ident: {_sentence(str(exc))}", file=sys.stderr)
        return exc.exit_code
    except np.linalg.LinAlgError as exc:
        print(f"ident: {_sentence(f'numerical failure ({exc})')}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ident: interrupted.", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
