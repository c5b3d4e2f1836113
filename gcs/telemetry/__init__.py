"""The zenoh telemetry key space: versioned schemas (schemas), sessions and the router (session), the
publisher, subscriber and command queryables (bus), and the monitor table (monitor). See docs/telemetry.md."""

from gcs.telemetry.schemas import (
    COMMANDS,
    TOPICS,
    CommandReply,
    SchemaError,
    cmd_key,
    decode,
    display_key,
    encode,
    key,
    validate_vehicle,
)

__all__ = [
    "COMMANDS",
    "TOPICS",
    "CommandReply",
    "SchemaError",
    "cmd_key",
    "decode",
    "display_key",
    "encode",
    "key",
    "validate_vehicle",
]
