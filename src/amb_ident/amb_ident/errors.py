"""Errors raised by the amb_ident package."""

from __future__ import annotations


class AmbIdentError(Exception):
    """Base class of every error raised by amb_ident."""


class ReductionError(AmbIdentError):
    """A model cannot be reduced as asked (e.g. the order is below the number of unstable poles)."""


class ErrorBoundError(AmbIdentError):
    """A multiplicative error or its bound W_r (eq. 2.13-2.14) cannot be computed as asked."""
