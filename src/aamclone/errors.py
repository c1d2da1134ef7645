"""Exceptions for expected failures: bad files, no face, incompatible models.

The command line prints these as one line (no traceback) and exits non-zero. Each subclasses
``ValueError`` (or ``OSError``) too, so library users can catch them the usual way.
"""

from __future__ import annotations


class AamcloneError(Exception):
    """Base class of every expected, user-facing failure."""


class LandmarkFileError(AamcloneError, ValueError):
    """A landmark file is missing, malformed or of an unknown format."""


class ModelFileError(AamcloneError, ValueError):
    """An ``.aam`` model file is truncated, tampered with, or of an unsupported version."""


class IncompatibleModelsError(AamcloneError, ValueError):
    """Two models cannot be used together (different landmark scheme or reference frame)."""


class NoFaceError(AamcloneError, ValueError):
    """No face was found where one was needed."""


class MediaError(AamcloneError, OSError):
    """A video or image cannot be read or written."""


class TrainingDataError(AamcloneError, ValueError):
    """The training data cannot make a model (too few usable samples, mismatched points)."""


class JobFileError(AamcloneError, ValueError):
    """A batch job file cannot be read or has an invalid row."""
