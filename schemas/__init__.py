"""Wire schemas of the AEMOT services: versioned pydantic messages, msgpack codec, key layout.

See ``schemas/README.md`` for the layout and the message list, and ``schemas/json/`` for the
JSON Schemas (for readers in other languages).
"""

from schemas.codec import Decoder, WireSchemaError, decode, decode_as, encode
from schemas.messages import (
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    Ack,
    EndOfStream,
    EventBatch,
    LifecycleUpdate,
    PatchRequest,
    ServiceError,
    ServiceStatus,
    TrackUpdate,
    Verdicts,
)

__all__ = [
    "MESSAGE_TYPES", "SCHEMA_VERSION", "Ack", "Decoder", "EndOfStream", "EventBatch",
    "LifecycleUpdate", "PatchRequest", "ServiceError", "ServiceStatus", "TrackUpdate",
    "Verdicts", "WireSchemaError", "decode", "decode_as", "encode",
]
