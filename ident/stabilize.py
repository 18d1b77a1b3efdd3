"""Stabilising an identified model's unstable modes (paper section 6).

Identified models of a system with a rigid-body mode often carry a real
eigenvalue just above 1 (the paper's Tables 2 and 3: ``lambda_13 = 1.0008``) or,
from closed-loop data, a pair just outside the unit circle (Table 4). Two fixes:

* ``real="one"``: an unstable real eigenvalue is set to exactly 1 (the paper's fix
  before ranking Table 5), i.e. a pure integrator; a real eigenvalue below -1 is
  set to -1. ``real="reflect"`` reflects it to ``1 / lambda`` instead.
* ``pair="reflect"``: an unstable pair is reflected into the unit circle,
  ``lambda -> 1 / conj(lambda)`` (same frequency, magnitude ``1/|lambda|``).

``B_hat`` and ``C_hat`` are kept, as in the paper; update them afterwards
(:mod:`ident.update`) to refit the data.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .modal import ModalForm, freq_damping


def stabilize(modal: ModalForm, real: str = "one", pair: str = "reflect") -> ModalForm:
    """Move unstable eigenvalues onto or into the unit circle.

    Parameters
    ----------
    modal : ModalForm
    real : {"one", "reflect", "none"}
        Fix for a real ``|lambda| > 1``: set it to ``sign(lambda)`` (the paper's),
        reflect it to ``1 / lambda``, or leave it.
    pair : {"reflect", "none"}
        Fix for a pair with ``|lambda| > 1``: ``1 / conj(lambda)``, or leave it.

    Returns
    -------
    ModalForm
        Same labels, input and output matrices; modified eigenvalues (and the
        frequency and damping of moved pairs).

    Examples
    --------
    >>> from ident.modal import modal_form
    >>> mf = modal_form(np.diag([1.0008, 0.5]), np.ones((2, 1)), np.ones((1, 2)), None, 1 / 300)
    >>> stabilize(mf).lam.real.tolist()
    [1.0, 0.5]
    """
    if real not in ("one", "reflect", "none") or pair not in ("reflect", "none"):
        raise ValueError(f"unknown stabilising choice real={real!r}, pair={pair!r}")
    lam = modal.lam.copy()
    modes = []
    for mode in modal.modes:
        i = mode.index[0]
        if mode.abs > 1.0 and mode.is_pair and pair == "reflect":
            new = 1.0 / np.conj(lam[i])
            lam[i], lam[i + 1] = new, np.conj(new)
            f, z = freq_damping(new, modal.dt)
            mode = dataclasses.replace(mode, lam=complex(new), freq_hz=f, zeta=z)
        elif mode.abs > 1.0 and not mode.is_pair and real != "none":
            new = np.sign(lam[i].real) if real == "one" else 1.0 / lam[i].real
            lam[i] = new
            mode = dataclasses.replace(mode, lam=complex(new))
        modes.append(mode)
    return dataclasses.replace(modal, lam=lam, modes=tuple(modes))
