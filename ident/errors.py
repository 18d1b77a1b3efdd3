"""The identifier's error hierarchy.

Every error a user can cause (a bad file, bad data, an impossible order, an
unknown mode label) is an :class:`IdentError`; each member also subclasses the
matching built-in so callers may catch either. ``ident``'s CLI turns any of them
into one sentence on standard error and exit code 2.
"""

from __future__ import annotations


class IdentError(Exception):
    """Base of every error the identifier raises on purpose."""

    #: process exit code the CLI uses for this kind of error
    exit_code = 2


class DataError(IdentError, ValueError):
    """Input/output data are missing, corrupt, too short, non-finite or unusable."""


class OrderError(IdentError, ValueError):
    """A model order or block-row count is out of range for the data."""


class ModelFileError(IdentError, ValueError):
    """A model file (or model matrices) is missing, malformed or of inconsistent shape."""


class LabelError(IdentError, ValueError):
    """A mode label does not exist in the model (the message lists the valid ones)."""
