"""The package's exception types; every message names the file, topic or parameter at fault."""


class AeroSysidError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(AeroSysidError, ValueError):
    """A parameter or configuration value is missing or out of range (names the parameter)."""


class BagError(AeroSysidError):
    """A rosbag2 cannot be read or written (names the bag and the fault)."""


class CheckpointError(AeroSysidError):
    """A model checkpoint is corrupt, unsafe or does not match what was asked for."""


class TrainingError(AeroSysidError):
    """The samples cannot train a model (too few finite samples, no positive weight)."""


class InvalidMessage(AeroSysidError, ValueError):
    """One incoming message is unusable; ``reason`` is a short counter key (e.g. ``'nan'``)."""

    def __init__(self, reason: str, detail: str = '') -> None:
        super().__init__(f'{reason}: {detail}' if detail else reason)
        self.reason = reason
        self.detail = detail
