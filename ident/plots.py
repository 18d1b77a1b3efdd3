"""Figures in the paper's style, written as PNG with matplotlib's Agg canvas.

* :func:`plot_singular_values` - the leading singular values of ``R`` (Figure 4).
* :func:`plot_outputs` - measured against simulated outputs (Figures 5-11), with a
  line where the identification window ends (data projection).
* :func:`plot_bode` - frequency responses of several models (Figure 12).

Figures are built on :class:`matplotlib.figure.Figure` directly (no pyplot state),
so plotting never opens a window or leaks figures.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .errors import IdentError
from .validate import frequency_response


def _figure(rows: int, cols: int = 1, size: tuple[float, float] | None = None):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size or (8.0, 2.2 * rows + 0.6))
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False)
    return fig, axes


def _save(fig, path: str | Path) -> None:
    try:
        fig.savefig(path, format="png", dpi=110)
    except OSError as exc:
        raise IdentError(f"cannot write the plot {path}: {exc.strerror or exc}") from None


def plot_singular_values(values: Sequence[float], path: str | Path, count: int = 50,
                         title: str = "") -> None:
    """Semilog plot of the first ``count`` singular values (the paper's Figure 4)."""
    values = np.asarray(values, dtype=float)[:count]
    fig, axes = _figure(1, size=(7.0, 4.0))
    ax = axes[0, 0]
    index = np.arange(1, len(values) + 1)
    ax.semilogy(index, np.where(values > 0, values, np.nan), "o-", markersize=3)
    ax.set_xlabel("index")
    ax.set_ylabel("singular value")
    ax.set_title(title or "Singular values of YY' - YU'(UU')+(YU')'")
    ax.grid(True, which="both", alpha=0.3)
    _save(fig, path)


def plot_outputs(t: np.ndarray, y: np.ndarray, simulated: Sequence[tuple[str, np.ndarray]],
                 path: str | Path, names: Sequence[str] = (), split: float | None = None,
                 title: str = "") -> None:
    """Measured outputs (solid) against one or more simulations (Figures 5-11).

    Parameters
    ----------
    t : ndarray, shape (K,)
    y : ndarray, shape (K, m)
        Measured (preprocessed) outputs.
    simulated : sequence of (label, ndarray (K, m))
        Model outputs, each drawn in its own line style.
    names : sequence of str
        Output names for the axis labels.
    split : float, optional
        Time at which the identification data ended (a vertical line).
    """
    y = np.asarray(y, dtype=float)
    m = y.shape[1]
    fig, axes = _figure(m)
    styles = [":", "-.", "--", (0, (1, 3))]
    for i in range(m):
        ax = axes[i, 0]
        ax.plot(t, y[:, i], "-", color="black", linewidth=1.0, label="measured")
        for j, (label, sim) in enumerate(simulated):
            ax.plot(t, np.asarray(sim)[:, i], linestyle=styles[j % len(styles)], linewidth=1.2,
                    label=label)
        if split is not None:
            ax.axvline(split, color="grey", linewidth=0.8)
        ax.set_ylabel(names[i] if i < len(names) else f"y{i + 1}")
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize="small")
    axes[-1, 0].set_xlabel("time (s)")
    if title:
        fig.suptitle(title)
    _save(fig, path)


def plot_bode(models: Sequence[tuple[str, object]], path: str | Path,
              freqs_hz: np.ndarray | None = None, input_index: int = 0) -> None:
    """Magnitude and phase per output of several models (the paper's Figure 12).

    Parameters
    ----------
    models : sequence of (label, Model)
        Models with the same outputs.
    freqs_hz : ndarray, optional
        Frequencies; log-spaced from 0.05 Hz to the Nyquist frequency by default.
    input_index : int
        Which input's responses to draw.
    """
    if not models:
        raise IdentError("no models to plot")
    first = models[0][1]
    m = first.C.shape[0]
    names = getattr(first, "outputs", ())
    fig, axes = _figure(m, 2, size=(10.0, 2.4 * m + 0.6))
    for label, model in models:
        nyquist = 0.5 / model.dt
        f = freqs_hz if freqs_hz is not None else np.logspace(np.log10(0.05),
                                                               np.log10(0.999 * nyquist), 600)
        h = frequency_response(model, f)[:, :, input_index]
        for i in range(min(m, h.shape[1])):
            mag = 20 * np.log10(np.maximum(np.abs(h[:, i]), 1e-300))
            axes[i, 0].semilogx(f, mag, label=label)
            phase = np.degrees(np.unwrap(np.angle(h[:, i])))
            phase -= 360.0 * np.round(phase[0] / 360.0)  # start within +-180 degrees
            axes[i, 1].semilogx(f, phase, label=label)
    for i in range(m):
        axes[i, 0].set_ylabel(f"{names[i] if i < len(names) else f'y{i + 1}'} (dB)")
        axes[i, 1].set_ylabel("phase (deg)")
        for ax in axes[i]:
            ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(fontsize="small")
    axes[-1, 0].set_xlabel("frequency (Hz)")
    axes[-1, 1].set_xlabel("frequency (Hz)")
    _save(fig, path)
