"""MCAP constants and the numpy layout of one Message record, shared by writer and reader."""

from __future__ import annotations

from typing import Final

import numpy as np

from puncture_rt.core.sample import SAMPLE_DTYPE
from puncture_rt.recording.schema import CDR_HEADER, cdr_string

SAMPLE_TOPIC: Final = "/puncture/sample"
EVENT_TOPIC: Final = "/puncture/event"
PROFILE: Final = "ros2"
MCAP_MAGIC: Final = b"\x89MCAP0\r\n"


def offered_qos_profiles(depth: int) -> str:
    """Channel metadata ``offered_qos_profiles`` as rosbag2 writes it (a YAML list, as text).

    Reliable, volatile, keep-last ``depth``, no deadline/lifespan (rosbag2 writes
    "infinite" as ``sec: 2147483647, nsec: 4294967295``), automatic liveliness. The
    numbers are rmw's enums: history 1 keep_last, reliability 1 reliable, durability 2
    volatile, liveliness 1 automatic. ``ros2 bag play`` offers these again.
    """
    inf = "\n    sec: 2147483647\n    nsec: 4294967295"
    return (f"- history: 1\n  depth: {int(depth)}\n  reliability: 1\n  durability: 2\n"
            f"  deadline:{inf}\n  lifespan:{inf}\n  liveliness: 1\n  liveliness_lease_duration:{inf}\n"
            "  avoid_ros_namespace_conventions: false")


#: channel metadata of /puncture/sample and /puncture/event
SAMPLE_CHANNEL_METADATA: Final[dict[str, str]] = {"offered_qos_profiles": offered_qos_profiles(1000)}
EVENT_CHANNEL_METADATA: Final[dict[str, str]] = {"offered_qos_profiles": offered_qos_profiles(100)}

MSG_OPCODE: Final = 0x05
REC_SIZE: Final = SAMPLE_DTYPE.itemsize


class PhaseLayout:
    """Precomputed message layout for one phase name (dtype and a filled template)."""

    __slots__ = ("dtype", "template")

    def __init__(self, name: str, channel_id: int) -> None:
        encoded = cdr_string(name)
        # one MCAP Message record: opcode, length, channel_id, sequence, log/publish time, data
        self.dtype = np.dtype([
            ("opcode", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"),
            ("log_time", "<u8"), ("publish_time", "<u8"), ("cdr_header", f"V{len(CDR_HEADER)}"),
            ("record", f"V{REC_SIZE}"), ("phase_name", f"V{len(encoded)}"),
        ])
        tmpl = np.zeros(1, dtype=self.dtype)
        tmpl["opcode"] = MSG_OPCODE
        tmpl["length"] = self.dtype.itemsize - 9
        tmpl["channel"] = channel_id
        tmpl["cdr_header"] = np.void(CDR_HEADER)
        tmpl["phase_name"] = np.void(encoded)
        self.template = tmpl
