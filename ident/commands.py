"""What each ``ident`` command does (the parser is in :mod:`ident.cli`).

Every command reads its data through :func:`ident.data.load_data` with the same
options (``--inputs``, ``--outputs``, ``--time``, ``--rate``, ``--start``,
``--duration``) and preprocesses them by a preset (``--preprocess``): the paper's
for rig data, none for other data. Commands that take a model (``modes``,
``reduce``, ``validate``) read the data as the model's fit did - its columns, its
sample rate when the file states none, its preprocessing - unless told otherwise.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path

from . import report
from .auto import AutoOptions
from .clustering import ClusterOptions
from .data import Dataset, load_data
from .errors import DataError, IdentError, OrderError
from .fit import fit, sweep
from .cli_json import (fit_json, frf_json, jsonable, modes_json, reduce_json, stabilization_json,
                       svd_json, sweep_json, validation_json)
from .model_file import Model, load_model, save_model
from .orse import default_block_rows, singular_values
from .preprocess import PreprocessOptions, preprocess
from .reduce import parse_labels
from .stability_diagram import Tolerances, stabilization
from .frf import h1_estimate
from .workflow import (
    mode_spread,
    mode_table,
    prepare,
    recorded_options,
    reduce_model,
    validate_model,
)

#: records this long get a progress line on standard error
LONG_RECORD = 100_000

#: library parameters whose flag is not ``--`` plus the name (with ``_`` as ``-``)
FLAGS: dict[str, str] = {}


def flag(parameter: str) -> str:
    """The command-line flag of a library parameter: ``"start"`` -> ``"--start"``."""
    return FLAGS.get(parameter, "--" + parameter.replace("_", "-"))


def in_flags(exc: IdentError) -> IdentError:
    """``exc`` worded for the command line: its parameters named by their flags.

    The library writes a parameter as ```name``` or ``name=VALUE``; the command line says
    ``--name`` and ``--name VALUE``. Words inside a file name are left alone.

    Examples
    --------
    >>> from ident.errors import DataError
    >>> str(in_flags(DataError("a.csv holds 3 s; start=5 is past its end", parameter="start")))
    'a.csv holds 3 s; --start 5 is past its end'
    >>> str(in_flags(DataError("choose the signals with `inputs` and `outputs`",
    ...                        parameter=("inputs", "outputs"))))
    'choose the signals with --inputs and --outputs'
    """
    text = str(exc)
    for name in exc.parameters:
        word = rf"(?<![\w./\\-]){re.escape(name)}"
        text = re.sub(word + "=", flag(name) + " ", text, count=1)
        text = text.replace(f"`{name}`", flag(name))
    if text == str(exc):
        return exc
    worded = type(exc)(text, parameter=exc.parameters)
    worded.__cause__ = exc.__cause__
    return worded


def speaks_flags(command: Callable[..., int]) -> Callable[..., int]:
    """Run ``command``, rewording the library errors it raises in flags (:func:`in_flags`)."""
    @functools.wraps(command)
    def run(args) -> int:
        try:
            return command(args)
        except IdentError as exc:
            worded = in_flags(exc)
            if worded is exc:
                raise
            raise worded from exc.__cause__
    return run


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


def emit_json(obj: dict) -> None:
    """Print one JSON object on standard output (non-finite numbers as null)."""
    print(json.dumps(jsonable(obj), allow_nan=False))


def note(text: str) -> None:
    """A message on standard error."""
    print(f"ident: {text}", file=sys.stderr)


# -- data and preprocessing --------------------------------------------------------------


def _read(args, path: str, start, duration, model: Model | None) -> Dataset:
    """``load_data`` with the command's column and rate options (or the model's)."""
    cols = model.source.get("columns") if model is not None else None
    cols = cols if isinstance(cols, dict) else {}
    inputs = args.inputs if args.inputs is not None else cols.get("inputs")
    outputs = args.outputs if args.outputs is not None else cols.get("outputs")
    fallback = 1.0 / model.dt if model is not None else None
    kwargs = dict(time=args.time, rate=args.rate, fallback_rate=fallback)
    try:
        return load_data(path, start, duration, inputs=inputs, outputs=outputs, **kwargs)
    except DataError:
        if model is None or (args.inputs is not None or args.outputs is not None) or not cols:
            raise
        # another kind of file than the fit's: its default signals, if they fit the model
        data = load_data(path, start, duration, **kwargs)
        if data.u.shape[1] != model.r or data.y.shape[1] != model.m:
            raise
        note(f"{path} lacks the fit's columns; using its {', '.join(data.inputs)} -> "
             f"{', '.join(data.outputs)}")
        return data


def load(args, path: str, start=None, duration=None, model: Model | None = None) -> Dataset:
    """Read the data of a command, with notes for incomplete, long or guessed data."""
    data = _read(args, path, start, duration, model)
    if data.note:
        note(f"warning: {path} is incomplete ({data.note})")
    if data.stop_note:
        note(f"note: {path}: {data.stop_note}")
    if data.gaps:
        note(f"note: {path} has {data.gaps}; the window {data.start:g} s + "
             f"{data.duration:g} s holds none")
    if data.samples >= LONG_RECORD:
        note(f"{data.samples} samples ({data.duration:.1f} s) loaded")
    if data.guessed:
        note(f"{path}: input {', '.join(data.inputs)}, outputs {', '.join(data.outputs)} "
             "(choose others with --inputs and --outputs)")
    if model is not None:
        if abs(data.dt - model.dt) > 1e-6 * model.dt:
            raise DataError(f"{path} is sampled at {1 / data.dt:g} Hz but the model at "
                            f"{1 / model.dt:g} Hz")
        if data.u.shape[1] != model.r or data.y.shape[1] != model.m:
            raise DataError(f"{path} gives {data.u.shape[1]} input(s) and {data.y.shape[1]} "
                            f"output(s) but the model has {model.r} and {model.m}; choose the "
                            "columns with --inputs and --outputs")
    return data


def fit_options(args, data: Dataset) -> PreprocessOptions:
    """The preprocessing of a fit: ``--preprocess`` (default by the kind of data)."""
    preset = "none" if args.no_preprocess else (args.preprocess or data.default_preset)
    if preset != "paper":
        given = [flag for flag, on in (
            ("--cutoff", args.cutoff is not None), ("--filter-mode", args.filter_mode is not None),
            ("--no-filter", args.no_filter), ("--no-bias", args.no_bias),
            ("--no-zero-mean", args.no_zero_mean), ("--no-zero-initial", args.no_zero_initial),
            ("--no-scale", args.no_scale)) if on]
        if given:
            how = ("--no-preprocess" if args.no_preprocess else f"--preprocess {preset}"
                   if args.preprocess else f"the default preprocessing of these data ({preset})")
            raise DataError(f"{', '.join(given)} set{'s' if len(given) == 1 else ''} a step of "
                            f"the paper preprocessing, which {how} does not run; drop "
                            f"{'it' if len(given) == 1 else 'them'} or use --preprocess paper")
        return PreprocessOptions.preset_named(preset)
    opts = PreprocessOptions.for_outputs(
        data.outputs,
        lowpass=not args.no_filter,
        mode=args.filter_mode or "zero-phase",
        cutoff_hz=50.0 if args.cutoff is None else args.cutoff,
        bias=not args.no_bias,
        zero_initial=not args.no_zero_initial,
        scale=not args.no_scale,
    )
    if args.no_zero_mean:
        opts = dataclasses.replace(opts, zero_mean=())
    if opts.lowpass and opts.cutoff_hz >= 0.5 / data.dt:
        note(f"warning: the {opts.cutoff_hz:g} Hz low-pass is not below the Nyquist frequency "
             f"{0.5 / data.dt:g} Hz; filtering skipped")
        opts = dataclasses.replace(opts, lowpass=False)
    return opts


def model_options(args, model: Model, data: Dataset) -> PreprocessOptions:
    """The preprocessing for a model's data: recorded, unless ``--preprocess`` says otherwise."""
    if args.no_preprocess:
        return PreprocessOptions.off()
    if args.preprocess:
        opts = PreprocessOptions.preset_named(args.preprocess, model.outputs)
        if opts.lowpass and opts.cutoff_hz >= 0.5 / data.dt:
            opts = dataclasses.replace(opts, lowpass=False)
        return opts
    return recorded_options(model)


def _fit_window(model: Model, args) -> tuple[float | None, float | None]:
    """The window the model was fitted on, unless --start/--duration override it."""
    src = model.source
    start = args.start if args.start is not None else src.get("start")
    duration = args.duration if args.duration is not None else src.get("duration")
    if args.start is not None and args.duration is None:
        duration = None
    return start, duration


# -- commands -------------------------------------------------------------------------


@speaks_flags
def cmd_fit(args) -> int:
    focus = getattr(args, "focus", "simulation")
    if focus == "prediction" and (args.no_innovation or getattr(args, "stream", False)):
        raise DataError("--focus prediction refines the model's Kalman gain on the data in "
                         "memory, so it cannot go with --no-innovation or --stream")
    if getattr(args, "stream", False):
        return _streamed(args, [args.order], args.block_rows)[0]
    data = load(args, args.file, args.start, args.duration)
    res = fit(data.u, data.y, data.dt, args.order, args.block_rows,
              preprocess_options=fit_options(args, data), inputs=data.inputs,
              outputs=data.outputs, source=data.source(), estimate_d=args.feedthrough,
              estimate_x0=args.x0 == "estimate", innovation=not args.no_innovation,
              uncertainty=not args.no_uncertainty, focus=focus)
    if not args.no_innovation and not res.model.has_innovation:
        note("the data cannot support a Kalman gain for this model (too few samples or a "
             "diverging simulation); the model file carries none")
    if args.out:
        save_model(res.model, args.out)
    if args.json:
        emit_json(fit_json(res))
    else:
        print(report.fit_text(res, data))
        if args.out:
            print(f"model written to {args.out}")
    return 0


def _stream_options(args) -> PreprocessOptions:
    """The preprocessing of a streamed fit: as ``fit_options``, the paper's by default."""
    from .model_file import RIG_OUTPUTS

    preset = "none" if args.no_preprocess else (args.preprocess or "paper")
    if preset != "paper":
        return PreprocessOptions.preset_named(preset)
    opts = PreprocessOptions.for_outputs(
        RIG_OUTPUTS, lowpass=not args.no_filter, mode=args.filter_mode or "zero-phase",
        cutoff_hz=50.0 if args.cutoff is None else args.cutoff, bias=not args.no_bias,
        zero_initial=not args.no_zero_initial, scale=not args.no_scale)
    if args.no_zero_mean:
        opts = dataclasses.replace(opts, zero_mean=())
    return opts


def _stream_source(args, block_rows):
    """The recording of ``--stream`` piece by piece, preprocessed as the flags say.

    Returns ``(path, chunks, stream, dt, options, scales, offsets)``; ``dt`` is a number
    or, when the rate is known only after a pass, a callable; ``scales`` is None without
    preprocessing.
    """
    from .data import recording_chunks
    from .stream import preprocessed

    path = Path(args.file)
    if path.suffix.lower() != ".mcap":
        raise DataError(f"--stream reads flexrig recordings (.mcap); {path} is not one")
    unsupported = [flag for flag, given in (("--start", args.start is not None),
                                            ("--duration", args.duration is not None),
                                            ("--inputs", args.inputs is not None),
                                            ("--outputs", args.outputs is not None),
                                            ("--time", args.time is not None)) if given]
    if unsupported:
        raise DataError(f"--stream fits the whole recording; {unsupported[0]} is not available "
                        "with it")
    if isinstance(block_rows, str):
        raise DataError("--stream shares one block-rows value among the orders; give a number")
    options = _stream_options(args)
    if options.lowpass and options.mode != "causal":
        raise DataError("--stream filters only causally: add --filter-mode causal (or "
                        "--no-filter, or --preprocess none)")
    if options.detrend == "linear":
        raise DataError("--stream cannot remove a straight line (--preprocess detrend needs the "
                        "whole record); use --preprocess mean or none")
    chunks, stream = recording_chunks(path)
    note(f"streaming {path}")
    rate = args.rate
    if rate is None and options.enabled:
        for _ in chunks():  # a first pass: the rate (and the spilled samples for the others)
            pass
    dt = 1.0 / (rate or stream.sample_rate_hz) if options.enabled else None
    scales = offsets = None
    if options.enabled:
        chunks, scales, offsets = preprocessed(chunks, dt, options)
    else:
        dt = lambda: 1.0 / (rate or stream.sample_rate_hz)  # noqa: E731
    return path, chunks, stream, dt, options, scales, offsets


def _streamed(args, orders, block_rows) -> tuple[int, list]:
    """``ident fit/sweep --stream``: the recording read piece by piece (:mod:`ident.stream`)."""
    from .model_file import RIG_INPUTS, RIG_OUTPUTS, model_from_modal
    from .stream import sweep_stream

    path, chunks, stream, dt, options, scales, offsets = _stream_source(args, block_rows)
    results = sweep_stream(chunks, dt, orders, block_rows, estimate_d=args.feedthrough,
                           estimate_x0=args.x0 == "estimate")
    if stream.lost_note:
        note(f"{path}: {stream.lost_note}")
    if scales is not None:
        recorded = dataclasses.replace(options, scales=tuple(float(x) for x in scales)
                                       if options.scale else None)
        prep = dict(recorded.to_dict(), offsets=[float(x) for x in offsets])
    else:
        prep = options.to_dict()
    models = []
    for res in results:
        modal = res.modal if scales is None else res.modal.scale_outputs(1.0 / scales)
        models.append(model_from_modal(modal, RIG_INPUTS, RIG_OUTPUTS, {
            "method": "orse", "order": res.order, "block_rows": res.block_rows,
            "samples": res.samples, "streamed": True, "preprocess": prep,
            "estimate_d": args.feedthrough, "estimate_x0": args.x0 == "estimate",
            "file": str(path)}))
    if getattr(args, "out", None):
        save_model(models[0], args.out)
    if args.json:
        emit_json(fit_json(results[0]) if len(orders) == 1 and args.command == "fit"
                  else sweep_json(results))
    else:
        for res in results:
            deltas = ", ".join(f"{d:.4g}" for d in res.delta)
            print(f"order {res.order}, block rows {res.block_rows}, {res.samples} samples "
                  f"(streamed, preprocessing {options.preset if options.enabled else 'none'}): "
                  f"delta {deltas}; mean {res.delta_mean:.4g}; "
                  f"{'stable' if res.stable else 'unstable'}")
        if getattr(args, "out", None):
            print(f"model written to {args.out}")
    return 0, models


@speaks_flags
def cmd_sweep(args) -> int:
    if getattr(args, "stream", False):
        return _streamed(args, parse_orders(args.orders), args.block_rows)[0]
    data = load(args, args.file, args.start, args.duration)
    orders = parse_orders(args.orders)
    progress = None
    if data.samples >= LONG_RECORD:
        note(f"fitting {len(orders)} orders")
        progress = lambda n: note(f"order {n} done")  # noqa: E731
    results = sweep(data.u, data.y, data.dt, orders, args.block_rows,
                    preprocess_options=fit_options(args, data), inputs=data.inputs,
                    outputs=data.outputs, source=data.source(), progress=progress,
                    estimate_d=args.feedthrough, estimate_x0=args.x0 == "estimate")
    if args.json:
        emit_json(sweep_json(results))
    else:
        print(report.sweep_text(results, data))
    return 0


@speaks_flags
def cmd_svd(args) -> int:
    if args.count < 1:
        raise IdentError(f"--count must be at least 1, got {args.count}")
    data = load(args, args.file, args.start, args.duration)
    q = default_block_rows(20) if args.block_rows is None else args.block_rows
    prep = preprocess(data.u, data.y, data.dt, fit_options(args, data))
    values = singular_values(prep.u, prep.y, q, args.count)
    if args.plot:
        from .plots import plot_singular_values

        plot_singular_values(values, args.plot, args.count,
                             f"{Path(args.file).name}: first {args.count} singular values, q = {q}")
    if args.json:
        emit_json(svd_json(values[: args.count], q, data.samples))
    else:
        print(report.svd_text(values[: args.count], q, data))
        if args.plot:
            print(f"plot written to {args.plot}")
    return 0


def _tolerances(args) -> Tolerances:
    return Tolerances(args.freq_tol, args.damping_tol, args.mac)


def _clustering(args) -> ClusterOptions:
    return ClusterOptions(args.cluster_distance, None, args.resolution)


@speaks_flags
def cmd_stabilization(args) -> int:
    if getattr(args, "stream", False):
        return _stabilization_streamed(args)
    data = load(args, args.file, args.start, args.duration)
    orders = parse_orders(args.orders)
    prep = preprocess(data.u, data.y, data.dt, fit_options(args, data))
    diagram = stabilization(prep.u, prep.y, data.dt, orders, args.block_rows,
                            tolerances=_tolerances(args), min_count=args.min_count,
                            clustering=_clustering(args), mrm_fraction=args.mrm_share)
    if args.plot:
        from .plots import plot_stabilization

        plot_stabilization(diagram, args.plot, prep.y,
                           title=f"{Path(args.file).name}: stabilisation diagram, "
                                 f"q = {diagram.block_rows}")
    if args.json:
        emit_json(stabilization_json(diagram))
    else:
        print(report.stabilization_text(diagram, data))
        if args.plot:
            print(f"plot written to {args.plot}")
    return 0


def _stabilization_streamed(args) -> int:
    """``ident stabilization --stream``: the diagram's lag sums gathered piece by piece."""
    from types import SimpleNamespace

    from .stream import stabilization_stream

    path, chunks, stream, dt, options, _, _ = _stream_source(args, args.block_rows)
    diagram = stabilization_stream(chunks, dt, parse_orders(args.orders), args.block_rows,
                                   tolerances=_tolerances(args), min_count=args.min_count,
                                   clustering=_clustering(args), mrm_fraction=args.mrm_share)
    if stream.lost_note:
        note(f"{path}: {stream.lost_note}")
    if args.plot:
        from .plots import plot_stabilization

        plot_stabilization(diagram, args.plot, None,
                           title=f"{path.name}: stabilisation diagram, q = {diagram.block_rows}")
    if args.json:
        emit_json(stabilization_json(diagram))
    else:
        window = SimpleNamespace(samples=diagram.samples, duration=diagram.samples * diagram.dt,
                                 start=0.0, path=f"{path}, streamed")
        print(report.stabilization_text(diagram, window))
        if args.plot:
            print(f"plot written to {args.plot}")
    return 0


def _preprocess_override(args, model: Model, data):
    """The preprocessing the user asked for on the command line, or None to take the one
    recorded in the model (``modes`` and ``reduce`` reuse the fit's preprocessing)."""
    if args.preprocess or args.no_preprocess:
        return model_options(args, model, data)
    return None


@speaks_flags
def cmd_modes(args) -> int:
    model = load_model(args.model)
    data = load(args, args.data, *_fit_window(model, args), model=model)
    options = _preprocess_override(args, model, data)
    table = mode_table(model, data.u, stabilize=args.stabilize, options=options, y=data.y)
    if not args.no_uncertainty:
        table = dataclasses.replace(table, spread=mode_spread(model, data.u, data.y,
                                                              options=options))
    if args.json:
        emit_json(modes_json(table))
    else:
        print(report.modes_text(table, model))
    return 0


@speaks_flags
def cmd_reduce(args) -> int:
    if args.keep is not None and args.by is not None:
        raise IdentError("give either --keep LABELS or --by mrm|msv|auto, not both")
    if args.keep is None and args.by is None:
        raise IdentError("give either --keep LABELS, --by mrm|msv with --order N, or --by auto")
    if args.by in ("mrm", "msv") and args.order is None:
        raise OrderError("--by mrm and --by msv need --order N (the reduced order)")
    if args.by == "auto" and args.order is not None:
        raise OrderError("--by auto chooses the order itself; --order is for --by mrm|msv")
    model = load_model(args.model)
    data = load(args, args.data, *_fit_window(model, args), model=model)
    keep = parse_labels(args.keep) if args.keep is not None else None
    auto = AutoOptions(_tolerances(args), args.min_fraction, args.mrm_share, args.max_order,
                       _clustering(args))
    x0 = args.x0 or ("estimate" if model.source.get("estimate_x0") else "zero")
    options = _preprocess_override(args, model, data)
    red = reduce_model(model, data.u, data.y, keep=keep, by=args.by, order=args.order,
                       update=args.update, stabilize=args.stabilize, options=options,
                       auto=auto, x0=x0)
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
        emit_json(reduce_json(red))
    else:
        print(report.reduce_text(red, model))
        if args.out:
            print(f"model written to {args.out}")
    return 0


@speaks_flags
def cmd_validate(args) -> int:
    model = load_model(args.model)
    data = load(args, args.data, args.start, args.duration, model=model)
    result, prep = validate_model(model, data.u, data.y,
                                  options=model_options(args, model, data), x0=args.x0,
                                  horizon=args.horizon)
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
        emit_json(validation_json(result))
    else:
        print(report.validate_text(result, model, data))
        if args.plot:
            print(f"plot written to {args.plot}")
    return 0


@speaks_flags
def cmd_bode(args) -> int:
    models = [(f"{Path(p).stem} (n = {m.n})", m) for p, m in
              ((p, load_model(p)) for p in args.models)]
    if len({(m.inputs, m.outputs) for _, m in models}) > 1:
        raise IdentError("the models have different inputs or outputs; plot them separately")
    from .plots import plot_bode

    measured = None
    if args.data:
        model = models[0][1]
        data = load(args, args.data, args.start, args.duration, model=model)
        prep = prepare(model, data.u, data.y, model_options(args, model, data))
        measured = h1_estimate(prep.u, prep.volts, data.dt, args.segment,
                               inputs=model.inputs, outputs=model.outputs)
    elif args.segment is not None:
        raise IdentError("`segment` is for the measured response; give `data` too",
                         parameter=("segment", "data"))
    plot_bode(models, args.plot, measured=measured)
    print(f"plot written to {args.plot}")
    return 0


@speaks_flags
def cmd_frf(args) -> int:
    data = load(args, args.file, args.start, args.duration)
    prep = preprocess(data.u, data.y, data.dt, fit_options(args, data))
    measured = h1_estimate(prep.u, prep.volts, data.dt, args.segment, inputs=data.inputs,
                           outputs=data.outputs)
    if args.plot:
        from .plots import plot_bode

        plot_bode([], args.plot, measured=measured)
    if args.json:
        emit_json(frf_json(measured))
    else:
        print(report.frf_text(measured, data))
        if args.plot:
            print(f"plot written to {args.plot}")
    return 0
