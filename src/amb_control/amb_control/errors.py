"""Errors raised by the amb_control package.

Every error says which field was wrong and what would have been accepted, so that a node can
reject a file or a parameter with a reason a user can act on.
"""

from __future__ import annotations

from amb_driver.framework.records import RecordError


class AmbControlError(Exception):
    """Base class of every error raised by amb_control."""


class ControllerFileError(AmbControlError):
    """A controller design file is missing, malformed, or inconsistent."""


class DesignError(AmbControlError):
    """A controller design cannot be computed or does not meet a requirement (e.g. unstable)."""


class DesignParamsError(DesignError):
    """A design parameter (YAML or dataclass field) is missing, of the wrong type or out of range."""


class DesignParamsFieldError(DesignParamsError, RecordError):
    """A field of a design-parameter record (``records``) refused: ``field`` names it, the message
    the accepted range and, from a file, ``file:line``."""


class AnalysisError(AmbControlError, ValueError):
    """Systems handed to the analysis do not fit together (sample time, channel counts)."""


class ControllerStateError(AmbControlError):
    """A saved controller state does not fit the controller it is restored into."""


class OrbitError(AmbControlError, ValueError):
    """Orbit reference settings are out of range, or the spin does not fit an encoder-synced orbit."""


class OrbitFieldError(OrbitError, RecordError):
    """A field of the orbit settings (``records``) refused: ``field`` names it, the message the
    accepted range."""


class ThresholdFileError(AmbControlError, RecordError):
    """A residual thresholds file is unreadable or malformed (``records``): names the file and line,
    the field and the accepted range."""


class AddonPluginError(AmbControlError, ValueError):
    """An add-on kind is unknown, or its registered plug-in cannot be loaded or is not an add-on
    plug-in: names the kind, the entry point and the kinds that are registered."""


class ChatterSettingsError(AmbControlError, RecordError):
    """A chatter detector setting (``chatter.ChatterSettings``) refused: ``field`` names it, the
    message the accepted range."""
