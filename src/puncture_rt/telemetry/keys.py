"""Zenoh key expressions of a rig's telemetry.

Every key lives under ``puncture/<rig>/``::

    puncture/<rig>/samples        every sample, batched (binary, see payloads)
    puncture/<rig>/status         ~10 Hz status (JSON)
    puncture/<rig>/events         transitions, faults, phase changes (JSON)
    puncture/<rig>/info           queryable: resolved config, version, start time, zid, last status (JSON)
    puncture/<rig>/alive          liveliness token while the rig's telemetry is up
    puncture/<rig>/cmd/<command>  remote commands stop|arm|start|recover (off by default)
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Final

from puncture_rt.core.errors import UsageError
from puncture_rt.core.lifecycle import REMOTE_COMMANDS

PREFIX: Final = "puncture"
#: Remote commands a rig understands (``puncture/<rig>/cmd/<name>``): the one command set's.
COMMANDS: Final[tuple[str, ...]] = tuple(c.value for c in REMOTE_COMMANDS)
#: A rig name is one key chunk: the same rule as ``Telemetry.rig_name`` and the rig file.
RIG_NAME_RE: Final = re.compile(r"^[A-Za-z0-9_\-]+$")
#: Stand-in for "any rig" in subscriptions.
ANY_RIG: Final = "*"


def check_rig_name(name: str, *, option: str = "rig name") -> str:
    """Return ``name`` if it is a valid rig name (or ``*``), else raise.

    Parameters
    ----------
    name
        Rig name, e.g. ``"bench-1"``.
    option
        What to call the value in the error message.

    Raises
    ------
    UsageError
        If ``name`` contains characters outside ``[A-Za-z0-9_-]``.
    """
    if name != ANY_RIG and not RIG_NAME_RE.match(name):
        raise UsageError(option=option, value=name, rule="rig names use only letters, digits, '_' and '-'")
    return name


@dataclass(frozen=True)
class RigKeys:
    """All key expressions of one rig (``rig="*"`` gives wildcard subscriptions).

    Parameters
    ----------
    rig
        Rig name, or ``"*"`` for every rig.
    """

    rig: str

    def __post_init__(self) -> None:
        check_rig_name(self.rig)

    @property
    def root(self) -> str:
        """``puncture/<rig>``."""
        return f"{PREFIX}/{self.rig}"

    @property
    def samples(self) -> str:
        """Batched sample stream."""
        return f"{self.root}/samples"

    @property
    def status(self) -> str:
        """Status at ~10 Hz."""
        return f"{self.root}/status"

    @property
    def events(self) -> str:
        """Lifecycle transitions, faults, phase changes, command results."""
        return f"{self.root}/events"

    @property
    def info(self) -> str:
        """Queryable with the resolved configuration."""
        return f"{self.root}/info"

    @property
    def alive(self) -> str:
        """Liveliness token of a live rig (``puncture-rt rigs``)."""
        return f"{self.root}/alive"

    @property
    def cmd_all(self) -> str:
        """Every command key of the rig (``puncture/<rig>/cmd/*``)."""
        return f"{self.root}/cmd/*"

    def cmd(self, command: str) -> str:
        """Key of one command, e.g. ``puncture/<rig>/cmd/stop``.

        Raises
        ------
        UsageError
            If ``command`` is not one of :data:`COMMANDS`.
        """
        if command not in COMMANDS:
            raise UsageError(option="command", value=command, rule=f"must be one of {', '.join(COMMANDS)}")
        return f"{self.root}/cmd/{command}"

    @property
    def everything(self) -> str:
        """``puncture/<rig>/**``."""
        return f"{self.root}/**"


def split_key(key: str) -> tuple[str, str] | None:
    """Split a received key into ``(rig, topic)``; ``topic`` may be ``"cmd/stop"``.

    Returns
    -------
    tuple of str or None
        ``None`` if the key is not under ``puncture/<rig>/``.
    """
    parts = key.split("/", 2)
    if len(parts) != 3 or parts[0] != PREFIX or not parts[1] or not parts[2]:
        return None
    return parts[1], parts[2]
