"""The one exception tree of tsic_ros.

Every error that the package raises on purpose derives from :class:`TsicError`, so a
command-line tool can turn any of them into a one-line message and a non-zero exit.
"""


class TsicError(Exception):
    """Base of every error raised on purpose by tsic_ros."""


class UsageError(TsicError):
    """A command line that the command cannot take; the message says what is wrong."""


class ConfigError(TsicError, ValueError):
    """A parameter or configuration value is invalid; the message names it."""


class CanError(TsicError):
    """Base of the CAN / hardware-layer errors."""


class TransportError(CanError):
    """The CAN bus could not be opened, read or written."""


class FrameError(CanError):
    """A frame could not be encoded or decoded (wrong ID, length or value)."""


class DriveFault(CanError):
    """The drive reported a fault or stopped answering."""


class BagError(TsicError):
    """A recording cannot be read or written; the message names the file."""


class WaitTimeout(TsicError, TimeoutError):
    """Something awaited did not happen in time; the message says what."""
