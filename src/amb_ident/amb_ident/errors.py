"""Errors raised by the amb_ident package."""

from __future__ import annotations

from amb_driver.errors import BagError  # noqa: F401  (one bag error for every package that reads bags)
from amb_driver.framework.records import RecordError


class AmbIdentError(Exception):
    """Base class of every error raised by amb_ident."""


class ReductionError(AmbIdentError):
    """A model cannot be reduced as asked (e.g. the order is below the number of unstable poles)."""


class ErrorBoundError(AmbIdentError):
    """A multiplicative error or its bound W_r (eq. 2.13-2.14) cannot be computed as asked."""


class HoarxError(AmbIdentError):
    """A high-order ARX model (eq. 2.7-2.8) cannot be estimated or realized from the data given."""


class FrdError(AmbIdentError):
    """A multisine or a frequency response (eq. 2.9-2.12) cannot be built from the data given."""


class TipError(AmbIdentError):
    """Tip dynamics (eq. 2.16-2.24) cannot be fitted or picked from the data given."""


class ModelFileError(AmbIdentError):
    """A model file is missing, malformed, or inconsistent (dimensions, sample time, values)."""


class ExcitationError(AmbIdentError, ValueError):
    """Excitation settings out of range; the message names the field and the accepted range."""


class ExcitationFieldError(ExcitationError, RecordError):
    """A field of an excitation, an experiment or a plan refused: ``field`` names it (in a plan
    ``experiments[i].<field>``), the message the accepted range and, from a file, ``file:line``."""


class IdentificationError(AmbIdentError, ValueError):
    """Identification settings or records are unusable; the message names the field and why."""


class IdentificationFieldError(IdentificationError, RecordError):
    """A field of the identification settings refused: ``field`` names it, the message the accepted
    range and, from a file, ``file:line``."""


class RunReportError(AmbIdentError):
    """A recorded run cannot be reported: its path is missing, holds no bag, or no bag is readable."""
