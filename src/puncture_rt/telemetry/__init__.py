"""Live telemetry over Zenoh: keys, payloads, publisher, subscriber, commands, monitor, replay.

See ``docs/telemetry.md`` for the keys, payload layouts, QoS and access control.
"""

from puncture_rt.telemetry.commands import CommandListener, RemoteCommand, parse_command, send_command
from puncture_rt.telemetry.keys import COMMANDS, RigKeys
from puncture_rt.telemetry.payloads import (
    PayloadError,
    SampleBatch,
    decode_json,
    decode_samples,
    encode_json,
    encode_samples,
)
from puncture_rt.telemetry.publisher import TelemetryPublisher, software_info
from puncture_rt.telemetry.session import check_command_config, load_config, open_session
from puncture_rt.telemetry.subscriber import Gap, TelemetrySubscriber, query_info

__all__ = [
    "COMMANDS",
    "CommandListener",
    "Gap",
    "PayloadError",
    "RemoteCommand",
    "RigKeys",
    "SampleBatch",
    "TelemetryPublisher",
    "TelemetrySubscriber",
    "check_command_config",
    "decode_json",
    "decode_samples",
    "encode_json",
    "encode_samples",
    "load_config",
    "open_session",
    "parse_command",
    "query_info",
    "send_command",
    "software_info",
]
