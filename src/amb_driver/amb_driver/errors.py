"""Error types of the amb_driver package; each names what was wrong and what would be accepted."""

from __future__ import annotations

from amb_driver.framework.records import RecordError


class AmbDriverError(Exception):
    """Base class of every error raised on purpose by amb_driver."""


class RigConfigError(AmbDriverError, RecordError):
    """A rig file (or a value merged into one) is malformed: names the YAML field path (with the file
    and line when it came from a file) and the accepted range."""


class SettingError(AmbDriverError, RecordError):
    """A runtime setting of the simulator (spin, disturbance, tip force) was refused: names the field and range."""


class CuttingError(AmbDriverError, RecordError):
    """A setting of the cut (``cutting.py``) was refused: names the field and the accepted range."""


class CommandError(AmbDriverError, ValueError):
    """A current command handed to the simulator has the wrong shape or non-finite entries."""


class BagError(AmbDriverError):
    """A bag cannot be written or read as asked (unknown topic, existing path, unreadable file)."""


class ReplayError(AmbDriverError, ValueError):
    """A bag cannot be replayed as asked: names the replay setting (bag, start_s, loop, topics) and
    what would be accepted."""

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")


class BackendError(AmbDriverError, ValueError):
    """A driver backend cannot be found, loaded or opened as asked, or refuses a change it cannot
    take: names the parameter (``backend``, one of the backend's own, or the driver parameter whose
    change is refused) and what would be accepted, or why the change cannot be made."""

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")
