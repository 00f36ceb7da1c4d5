"""AEMOT core: asynchronous multi-object tracking with an event camera.

numpy/numba only; no transport, serialisation or service code lives here.
"""

from aemot_core.errors import AemotError, CapacityError, ConfigError, InputError
from aemot_core.events import EVENT_DTYPE

__all__ = ["AemotError", "CapacityError", "ConfigError", "InputError", "EVENT_DTYPE"]
__version__ = "0.1.0"
