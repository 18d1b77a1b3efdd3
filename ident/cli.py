"""``ident``: the offline identifier's command line (``docs/cli-json.md`` has its JSON shapes).

::

    ident fit FILE --order N [--block-rows Q] [--x0 zero|estimate] [--feedthrough]
              [--focus simulation|prediction] [--out MODEL.json] [--json]
    ident sweep FILE --orders 13-20 [--block-rows Q|5n] [--json]
    ident svd FILE [--block-rows Q] [--count 50] [--plot PNG] [--json]
    ident stabilization FILE --orders 4-40 [--block-rows Q] [--plot PNG] [--json] [--stream]
    ident modes MODEL.json --data FILE [--stabilize] [--json]
    ident reduce MODEL.json --data FILE (--keep 1/2,7/8,9/10,13 | --by mrm|msv --order N
              | --by auto) [--update B|C|none] [--stabilize] [--out MODEL.json] [--plot PNG]
              [--json]
    ident validate MODEL.json --data FILE [--horizon K|inf] [--x0 zero|estimate] [--plot PNG]
              [--json]
    ident bode MODEL.json [MODEL.json ...] --plot PNG [--data FILE [--segment N]]
    ident frf FILE [--segment N] [--plot PNG] [--json]

    data options of every command that reads data:
        [--inputs COLS] [--outputs COLS] [--time COL] [--rate HZ] [--start S] [--duration S]
        [--preprocess paper|none|detrend|mean] [--no-preprocess]

FILE is a flexrig recording (``.mcap``), a text file (``.csv``, ``.txt``, ...; with a
header of names or without), ``.npz`` or MATLAB ``.mat``. ``--json`` prints exactly
one JSON object on standard output; messages go to standard error. Bad input (a
missing or corrupt file, unknown columns, NaNs, no sample rate, too few samples, an
impossible order, a constant input, an unknown mode label) ends with one sentence
on standard error and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
from collections.abc import Callable, Sequence
from typing import Any

from cliutil import (
    EXIT_OK,
    EXIT_USAGE,
    error_line,
    exit_code,
    output_over_input,
    refusal,
    silence_stdout,
)
from cliutil import Parser as _Parser

from .choices import FOCUS_CHOICES, PER_ORDER, PRESETS
from .errors import IdentError

__all__ = ["build_parser", "main"]  # parse_orders is importable too (module __getattr__)


class _LazyCommands:
    """Stands for :mod:`ident.commands` until a command runs.

    ``commands.cmd_fit`` is a function that imports the real module (numpy, scipy and
    every numerical submodule) when called, so building the parser, ``ident --help``
    and usage errors import none of them (``tests/test_startup.py``).
    """

    def __getattr__(self, name: str) -> Callable[..., Any]:
        def run(*args: Any, **kwargs: Any) -> Any:
            return getattr(importlib.import_module("ident.commands"), name)(*args, **kwargs)

        run.__name__ = run.__qualname__ = name
        return run


commands = _LazyCommands()


def __getattr__(name: str) -> Any:
    if name == "parse_orders":  # ident.cli.parse_orders, still importable from here
        from .commands import parse_orders

        return parse_orders
    raise AttributeError(f"module 'ident.cli' has no attribute {name!r}")


def _is_linalg_error(exc: BaseException) -> bool:
    """True for numpy's LinAlgError (numpy is imported only once a command runs)."""
    numpy = sys.modules.get("numpy")
    return numpy is not None and isinstance(exc, numpy.linalg.LinAlgError)


DATA_HELP = (
    "FILE: a flexrig recording (.mcap), a text file (.csv/.txt/.dat/.tsv/.asc: columns separated "
    "by commas, semicolons, tabs or spaces, with a header line of names or none), .npz or "
    "MATLAB .mat. Choose the signals with --inputs/--outputs (header names, NPZ keys, MAT "
    "variables, name[j] for a column of a matrix, 0-based numbers for text columns); by "
    "default a text file's first column is the input and the others are outputs, and a file "
    "holding u and y uses them. The sample rate comes from --rate, a dt/rate entry of the "
    "file, or a time column (t, time, time_s, ...).")

SWEEP_BLOCK_ROWS_HELP = (
    "Hankel block rows: a number for every order, or 5n for the paper's q = 5n per order "
    "(as its Tables 2-4; one decomposition per order). Default: one q = 5 x the largest "
    "order for all orders, so one R and one decomposition serve the whole sweep (about the "
    "cost of one fit at the largest order)")


def _block_rows(text: str) -> int | str:
    if text.strip().lower() == PER_ORDER:
        return PER_ORDER
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"block rows must be a number or {PER_ORDER}, "
                                         f"got {text!r}") from None


def _data_args(p: argparse.ArgumentParser, what: str, model: bool = False) -> None:
    g = p.add_argument_group("data" + (" (default: as the model's fit read them)" if model
                                       else ""))
    g.add_argument("--inputs", "--input", dest="inputs", metavar="COLS", default=None,
                   help="input columns, comma-separated (names or 0-based numbers)")
    g.add_argument("--outputs", "--output", dest="outputs", metavar="COLS", default=None,
                   help="output columns (default: the other columns)")
    g.add_argument("--time", metavar="COL", default=None,
                   help="the time column (t, time, time_s, ... are found by themselves)")
    g.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="sample rate in Hz (overrides the file's)" +
                        ("; default: the file's, else the model's" if model else ""))
    g.add_argument("--start", type=float, default=None, metavar="S",
                   help=f"window start in seconds from the first sample ({what})")
    g.add_argument("--duration", type=float, default=None, metavar="S",
                   help="window length in seconds (default: to the end)")


def _prep_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("preprocessing")
    g.add_argument("--preprocess", choices=PRESETS, default=None,
                   help="paper: the paper's section 6 steps (the default for rig recordings); "
                        "none (the default for other files); detrend: remove a straight line "
                        "from every input and output; mean: remove their means")
    g.add_argument("--no-preprocess", action="store_true", help="the same as --preprocess none")
    g.add_argument("--no-filter", action="store_true", help="paper: no 50 Hz low-pass")
    g.add_argument("--filter-mode", choices=("zero-phase", "causal"), default=None,
                   help="paper: forward-backward (default) or forward-only filtering")
    g.add_argument("--cutoff", type=float, default=None, metavar="HZ",
                   help="paper: low-pass cut-off (default 50)")
    g.add_argument("--no-bias", action="store_true", help="paper: keep the sensor offsets")
    g.add_argument("--no-zero-mean", action="store_true",
                   help="paper: do not make the strain outputs zero mean")
    g.add_argument("--no-zero-initial", action="store_true",
                   help="paper: do not force y(1) = 0")
    g.add_argument("--no-scale", action="store_true",
                   help="paper: do not scale the outputs to the input's peak")


def _model_prep_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("preprocessing (default: the model's recorded preprocessing)")
    g.add_argument("--preprocess", choices=PRESETS, default=None,
                   help="preprocess the data by this preset instead")
    g.add_argument("--no-preprocess", action="store_true",
                   help="use the raw data (the same as --preprocess none)")


def _x0_args(p: argparse.ArgumentParser, default: str | None, what: str) -> None:
    p.add_argument("--x0", choices=("zero", "estimate"), default=default,
                   help=f"initial state: zero (at rest) or estimated by least squares {what}")


def _tolerance_args(g) -> None:
    g.add_argument("--freq-tol", type=float, default=0.01, metavar="R",
                   help="the diagram's classes: largest relative frequency change between "
                        "orders (default 0.01)")
    g.add_argument("--damping-tol", type=float, default=0.05, metavar="R",
                   help="the diagram's classes: largest relative damping change between "
                        "orders (default 0.05)")
    g.add_argument("--mac", type=float, default=0.95, metavar="V",
                   help="the diagram's classes: smallest MAC of the mode shapes between "
                        "orders (default 0.95)")


def _cluster_args(g) -> None:
    g.add_argument("--cluster-distance", type=float, default=None, metavar="D",
                   help="linkage cut-off of the pole clustering, in units of relative "
                        "frequency + damping + (1 - MAC) (default: from the data)")
    g.add_argument("--resolution", type=float, default=None, metavar="HZ",
                   help="real poles decaying more slowly than this are one (default 6 / record "
                        "length in seconds)")


def _stream_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--stream", action="store_true",
                   help="read a recording (.mcap) piece by piece: memory bounded by the piece "
                        "and the block rows, not by the record's length (for records larger "
                        "than memory); the whole file; the paper's preprocessing needs "
                        "--filter-mode causal (or --no-filter), or give --preprocess none|mean")


def _add(sub, name: str, help_text: str, func, **kwargs) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=help_text, description=help_text + ". " + DATA_HELP,
                       **kwargs)
    p.set_defaults(func=func)
    return p


def build_parser() -> argparse.ArgumentParser:
    """The ``ident`` argument parser."""
    parser = _Parser(
        prog="ident",
        description="Offline system identification: ORSE subspace fits, stabilisation "
                    "diagrams, modal ranking (MRM), reduction and least-squares updating, "
                    "for the flexible manipulator's recordings and for anyone's data files.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = _add(sub, "fit", "identify a model of order N (ORSE)", commands.cmd_fit)
    p.add_argument("file", help="the data file")
    p.add_argument("--order", type=int, required=True, metavar="N")
    p.add_argument("--block-rows", type=int, default=None, metavar="Q",
                   help="Hankel block rows, greater than N (default 5N, the paper's)")
    _x0_args(p, "zero", "jointly with B (and D)")
    p.add_argument("--feedthrough", action="store_true",
                   help="estimate the direct term D (default D = 0, as on the rig)")
    _data_args(p, "default 0")
    _prep_args(p)
    p.add_argument("--no-uncertainty", action="store_true",
                   help="skip the modes' standard deviations from independent data segments")
    p.add_argument("--no-innovation", action="store_true",
                   help="skip the Kalman gain K and innovation covariance")
    p.add_argument("--focus", choices=FOCUS_CHOICES, default="simulation",
                   help="estimate the model for simulation (default: ORSE's model, then K) or "
                        "for one-step prediction (A, B, C, K refined together by the "
                        "prediction-error method; small models only)")
    p.add_argument("--out", metavar="MODEL.json", help="write the model file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    _stream_arg(p)

    p = _add(sub, "sweep", "fit a range of orders (Tables 2-4)", commands.cmd_sweep)
    p.add_argument("file")
    p.add_argument("--orders", required=True, metavar="LIST", help="e.g. 13-20 or 13,15,17")
    p.add_argument("--block-rows", type=_block_rows, default=None, metavar="Q|5n",
                   help=SWEEP_BLOCK_ROWS_HELP)
    _x0_args(p, "zero", "jointly with B (and D)")
    p.add_argument("--feedthrough", action="store_true", help="estimate the direct term D")
    _data_args(p, "default 0")
    _prep_args(p)
    p.add_argument("--json", action="store_true")
    _stream_arg(p)

    p = _add(sub, "svd", "singular values of YY'-YU'(UU')+UY' (Figure 4)", commands.cmd_svd)
    p.add_argument("file")
    p.add_argument("--block-rows", type=int, default=None, metavar="Q", help="default 100")
    p.add_argument("--count", type=int, default=50, metavar="N", help="how many (default 50)")
    p.add_argument("--plot", metavar="PNG")
    _data_args(p, "default 0")
    _prep_args(p)
    p.add_argument("--json", action="store_true")

    p = _add(sub, "stabilization", "stabilisation diagram: the poles of every order, which "
             "stay put, and the physical poles", commands.cmd_stabilization,
             aliases=["stabilisation"])
    p.add_argument("file")
    p.add_argument("--orders", required=True, metavar="LIST", help="e.g. 4-40")
    p.add_argument("--block-rows", type=int, default=None, metavar="Q",
                   help="one q for all orders (one R, one decomposition); default 5 x the "
                        "largest order")
    g = p.add_argument_group("stability")
    _tolerance_args(g)
    g.add_argument("--min-count", type=int, default=None, metavar="N",
                   help="orders a physical pole's cluster must span (default: 30%% of the "
                        "best-supported cluster's, at least 3)")
    g.add_argument("--mrm-share", type=float, default=None, metavar="R",
                   help="smallest MRM of a physical pole's mode, as a share of the largest, in "
                        "the model of its highest order (default: a tenth of that model's "
                        "mean prediction-error ratio, within 0.01-0.1)")
    _cluster_args(g)
    p.add_argument("--plot", metavar="PNG", help="the diagram: frequency against order")
    _data_args(p, "default 0")
    _prep_args(p)
    p.add_argument("--json", action="store_true")
    _stream_arg(p)

    p = _add(sub, "modes", "MRM and MSV of every mode (Tables 5, 7, 9)", commands.cmd_modes)
    p.add_argument("model", metavar="MODEL.json")
    p.add_argument("--data", required=True, metavar="FILE", help="the identification data")
    p.add_argument("--stabilize", action="store_true",
                   help="set an unstable real eigenvalue to 1 and reflect unstable pairs first")
    p.add_argument("--no-uncertainty", action="store_true",
                   help="skip the modes' standard deviations from independent data segments")
    _data_args(p, "default: the model's fit window", model=True)
    _model_prep_args(p)
    p.add_argument("--json", action="store_true")

    p = _add(sub, "reduce", "keep modes, update B or C (Tables 6, 8, 10)", commands.cmd_reduce)
    p.add_argument("model", metavar="MODEL.json")
    p.add_argument("--data", required=True, metavar="FILE")
    p.add_argument("--keep", metavar="LABELS", help="e.g. 1/2,7/8,9/10,13")
    p.add_argument("--by", choices=("mrm", "msv", "auto"),
                   help="rank the modes (with --order), or auto: keep the modes stable across "
                        "orders of a stabilisation diagram and significant by MRM")
    p.add_argument("--order", type=int, metavar="N", help="reduced order for --by mrm|msv")
    p.add_argument("--update", choices=("B", "C", "none"), default="B",
                   help="least-squares update of the input (default) or output matrix")
    p.add_argument("--stabilize", action="store_true",
                   help="set an unstable real eigenvalue to 1 and reflect unstable pairs first")
    _x0_args(p, None, "(default: as the model's fit)")
    g = p.add_argument_group("--by auto")
    _tolerance_args(g)
    g.add_argument("--min-fraction", type=float, default=None, metavar="R",
                   help="share of the diagram's orders a kept mode's cluster must span "
                        "(default: from the cluster sizes)")
    _cluster_args(g)
    g.add_argument("--mrm-share", type=float, default=None, metavar="R",
                   help="smallest MRM kept, as a share of the largest (default: a tenth of "
                        "the model's mean prediction-error ratio, within 0.01-0.1)")
    g.add_argument("--max-order", type=int, default=None, metavar="N",
                   help="highest order of the diagram (default twice the model's)")
    _data_args(p, "default: the model's fit window", model=True)
    _model_prep_args(p)
    p.add_argument("--out", metavar="MODEL.json")
    p.add_argument("--plot", metavar="PNG", help="measured against the three models (Figure 11)")
    p.add_argument("--json", action="store_true")

    p = _add(sub, "validate", "prediction errors and fit percent on data (projection, "
             "matching)", commands.cmd_validate)
    p.add_argument("model", metavar="MODEL.json")
    p.add_argument("--data", required=True, metavar="FILE")
    p.add_argument("--horizon", type=_horizon, default=math.inf, metavar="K|inf",
                   help="compare the K-step-ahead predictions of the model's innovation form "
                        "(its Kalman gain); inf (the default) compares the simulation")
    _x0_args(p, "zero", "on these data")
    _data_args(p, "default 0; default duration: the whole file", model=True)
    _model_prep_args(p)
    p.add_argument("--plot", metavar="PNG", help="measured against simulated outputs")
    p.add_argument("--json", action="store_true")

    p = sub.add_parser("bode", help="frequency responses of models (Figure 12), with --data "
                       "the measured H1 estimate and its coherence beside them",
                       description="Magnitude and phase of every input-output pair of the "
                       "models; with --data FILE also the H1 estimate of the data (Welch "
                       "cross-spectra) and its coherence, the data preprocessed as the first "
                       "model's fit recorded. " + DATA_HELP)
    p.add_argument("models", nargs="+", metavar="MODEL.json")
    p.add_argument("--plot", required=True, metavar="PNG")
    p.add_argument("--data", metavar="FILE", help="overlay the measured frequency response")
    p.add_argument("--segment", type=int, default=None, metavar="N",
                   help="Welch segment length in samples (default: the largest power of two "
                        "giving 8 segments)")
    _data_args(p, "default: the whole file", model=True)
    _model_prep_args(p)
    p.set_defaults(func=commands.cmd_bode)

    p = _add(sub, "frf", "measured frequency response: H1 estimate from Welch cross-spectra "
             "and coherence for every input-output pair", commands.cmd_frf)
    p.add_argument("file")
    p.add_argument("--segment", type=int, default=None, metavar="N",
                   help="Welch segment length in samples (default: the largest power of two "
                        "giving 8 segments)")
    p.add_argument("--plot", metavar="PNG", help="magnitude, phase and coherence")
    _data_args(p, "default 0")
    _prep_args(p)
    p.add_argument("--json", action="store_true")

    from . import design_command  # noqa: PLC0415 - the design's flags live with its command

    design_command.add_parser(sub)
    return parser


def _horizon(text: str) -> float:
    if text.strip().lower() in ("inf", "infinity"):
        return math.inf
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"the horizon must be a whole number of steps or inf, "
                                         f"got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"the horizon must be at least 1 step, got {value}")
    return value


def _sentence(text: str) -> str:
    text = " ".join(str(text).split()).rstrip(".")
    path_first = any(c in text.split(" ", 1)[0] for c in "./\\")  # never change a file's name
    return ((text if path_first else text[:1].upper() + text[1:]) + ".") if text else "Failed."


def _refuse_output_over_input(args: argparse.Namespace) -> None:
    """No ``--out`` or ``--plot`` may name a file the command reads (links included)."""
    inputs = [("the data file", getattr(args, "file", None)),
              ("the model file", getattr(args, "model", None)),
              ("the --data file", getattr(args, "data", None))]
    inputs += [("a model file", m) for m in getattr(args, "models", None) or ()]
    outputs = [("--out", getattr(args, "out", None)), ("--plot", getattr(args, "plot", None))]
    hit = output_over_input(outputs, inputs)
    if hit is not None:
        raise IdentError(refusal(hit))
    for flag, path in outputs:  # a model or a figure never replaces a recording
        if path is not None and _is_recording(path):
            raise IdentError(f"{flag} {path} is a flexrig recording; writing it would destroy "
                             f"it, so choose another {flag} path")


def _is_recording(path: str) -> bool:
    try:
        with open(path, "rb") as fh:
            return fh.read(8) == b"\x89MCAP0\r\n"
    except OSError:
        return False


def _one_line_warnings() -> None:
    """A Python warning reaches the user as ``ident: warning: TEXT``, without source lines."""
    import warnings

    def show(message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ANN001
        try:
            print(f"ident: warning: {' '.join(str(message).split())}", file=sys.stderr)
        except (OSError, ValueError):
            pass

    warnings.showwarning = show


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``ident``; returns the exit code (0 ok, 2 bad input, 130 interrupted)."""
    if argv is None:
        _one_line_warnings()
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, or a usage error argparse has already reported
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    try:
        _refuse_output_over_input(args)
        return int(args.func(args))
    except IdentError as exc:
        print(error_line("ident", _sentence(str(exc))), file=sys.stderr)
        return exit_code(exc)
    except MemoryError:  # an allocation no estimate foresaw
        print(error_line("ident", "Not enough memory for this work; use fewer outputs, block "
                         "rows or samples."), file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt as exc:
        print("ident: interrupted.", file=sys.stderr)
        return exit_code(exc)
    except BrokenPipeError:
        # the reader of our output went away (ident ... | head): not an error of ours
        silence_stdout()
        return EXIT_OK
    except Exception as exc:
        if not _is_linalg_error(exc):
            raise
        print(error_line("ident", _sentence(f"numerical failure ({exc})")), file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
