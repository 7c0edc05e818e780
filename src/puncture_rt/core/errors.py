"""The project's exception hierarchy: one root, subclasses that also inherit a built-in.

Messages are built from typed arguments so that every error names the file, the
field, the value and the rule. Only the CLI catches these and maps them to exit codes.
"""

from __future__ import annotations

from pathlib import Path


class PunctureError(Exception):
    """Root of every error raised by puncture-rt."""

    exit_code: int = 1


class ConfigError(PunctureError, ValueError):
    """A configuration file or value breaks a rule.

    Parameters
    ----------
    source
        The file (or ``"<defaults>"``) the value came from.
    field
        Dotted path of the offending field, e.g. ``"gains.rho"``.
    rule
        The rule that was broken, in words.
    """

    exit_code = 2

    def __init__(self, *, source: str | Path, field: str, rule: str) -> None:
        self.source = str(source)
        self.field = field
        self.rule = rule
        where = f"{self.source}: {field}: " if field else f"{self.source}: "
        super().__init__(f"{where}{rule}")


class UsageError(PunctureError, ValueError):
    """A command-line argument is invalid (unknown controller name, bad rate, ...)."""

    exit_code = 2

    def __init__(self, *, option: str, value: object, rule: str) -> None:
        self.option = option
        self.value = value
        super().__init__(f"{option}={value!r}: {rule}")


class HardwareError(PunctureError, RuntimeError):
    """Setting up a HAL backend failed (driver missing, device absent, channel refused)."""

    exit_code = 3

    def __init__(self, *, backend: str, reason: str) -> None:
        self.backend = backend
        super().__init__(f"{backend} backend: {reason}")


class DaqError(HardwareError):
    """A DAQmx call failed while setting up the NI backend; keeps the DAQmx status code.

    Parameters
    ----------
    backend
        Backend name (``"nidaq"``).
    reason
        What failed, one line.
    code
        DAQmx status code (negative: error), or None when no DAQmx call failed.
    device, task, channel
        Where it failed (NI device, DAQmx task name, physical channel); "" when not known.
    """

    def __init__(self, *, backend: str, reason: str, code: int | None = None, device: str = "",
                 task: str = "", channel: str = "") -> None:
        self.code = code
        self.device = device
        self.task = task
        self.channel = channel
        where = ", ".join(f"{k} {v}" for k, v in (("device", device), ("task", task), ("channel", channel)) if v)
        head = f"DAQmx {code}" if code is not None else ""
        if where:
            head = f"{head} ({where})" if head else f"{where}"
        super().__init__(backend=backend, reason=f"{head}: {reason}" if head else reason)


class DaqNotFoundError(DaqError):
    """The NI-DAQmx driver (C library) is not installed or cannot be loaded."""


class RealtimeSetupError(PunctureError, RuntimeError):
    """``--require-rt`` was given and a real-time setup step was refused."""

    exit_code = 3

    def __init__(self, *, step: str, reason: str) -> None:
        self.step = step
        super().__init__(f"real-time setup step {step!r} refused: {reason}")


class LifecycleError(PunctureError, RuntimeError):
    """A lifecycle command arrived in a state that does not allow it."""

    exit_code = 2

    def __init__(self, *, command: str, state: str) -> None:
        self.command = command
        self.state = state
        super().__init__(f"command {command!r} not allowed in state {state!r}")


class RecordingError(PunctureError, OSError):
    """An MCAP file cannot be read or written."""

    exit_code = 2

    def __init__(self, *, path: str | Path, reason: str) -> None:
        self.path = str(path)
        super().__init__(f"{self.path}: {reason}")


class SweepEngineError(PunctureError, RuntimeError):
    """A sweep engine (the Ray cluster) is not installed, not reachable or lost its tasks."""

    exit_code = 3

    def __init__(self, *, engine: str, reason: str) -> None:
        self.engine = engine
        super().__init__(f"{engine} engine: {reason}")
