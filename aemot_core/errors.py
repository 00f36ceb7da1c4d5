"""Exception hierarchy. Every error says what was wrong, where, and how to fix it."""


class AemotError(Exception):
    """Base class of every error raised on purpose by AEMOT."""


class ConfigError(AemotError, ValueError):
    """A configuration value or file is invalid."""


class InputError(AemotError, ValueError):
    """Event input is malformed (wrong fields, out-of-range values, time going backwards...)."""


class FormatError(InputError):
    """A file cannot be decoded (unknown format, truncated, corrupt)."""


class SchemaError(AemotError, ValueError):
    """A wire message does not match its schema."""


class CapacityError(AemotError, RuntimeError):
    """A fixed-capacity buffer is full; the message names the config value to raise."""


class ModelError(AemotError, ValueError):
    """A classifier model file is missing, corrupt or of the wrong shape."""
