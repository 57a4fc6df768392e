"""Errors raised by the rectifier_control package.

Every error says which field (or argument) was wrong and what would have been accepted, so that a
node can reject a file or a parameter with a reason a user can act on.
"""

from __future__ import annotations

from amb_driver.framework.records import RecordError


class RectifierError(Exception):
    """Base class of every error raised on purpose by rectifier_control."""


class CircuitConfigError(RectifierError, RecordError):
    """A circuit or controller-design file (or field) is malformed: names the field, the accepted range
    and, from a file, its line."""


class SetpointError(RectifierError, ValueError):
    """A DC-voltage setpoint has no equilibrium (eq. 8.8-8.9); the message quotes the limit."""


class ModeError(RectifierError, ValueError):
    """A controller mode was refused: an unknown one (the message names the accepted modes) or an add-on
    while the source is out of synchronism (the message quotes the measured frequency and the tolerance)."""


class DesignError(RectifierError):
    """A controller design cannot be computed or does not meet a requirement (e.g. unstable, singular)."""
