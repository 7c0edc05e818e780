"""The rig's NI-DAQmx channels: physical channel names, the AO task's limits, the AI terminal tables."""

from __future__ import annotations

from puncture_rt.config.rig import RigConfig, TerminalConfig
from puncture_rt.core.errors import HardwareError
from puncture_rt.hal import _nidaq_c as C

_BACKEND = "nidaq"
_LOCAL_PREFIXES = ("ai", "ao", "port", "ctr", "pfi")

#: terminal configurations each product family's AI accepts (the device's own answer, when
#: it gives one, decides; this table is the fallback and the docs' source)
FAMILY_TERMINALS: dict[int, frozenset[TerminalConfig]] = {
    C.CATEGORY_X_SERIES: frozenset({TerminalConfig.DEFAULT, TerminalConfig.RSE, TerminalConfig.NRSE,
                                    TerminalConfig.DIFFERENTIAL}),
    C.CATEGORY_M_SERIES: frozenset({TerminalConfig.DEFAULT, TerminalConfig.RSE, TerminalConfig.NRSE,
                                    TerminalConfig.DIFFERENTIAL}),
}

#: our TerminalConfig → the nidaqmx.constants.TerminalConfiguration member name
NI_TERMINAL: dict[TerminalConfig, str] = {
    TerminalConfig.DEFAULT: "DEFAULT", TerminalConfig.RSE: "RSE", TerminalConfig.NRSE: "NRSE",
    TerminalConfig.DIFFERENTIAL: "DIFF", TerminalConfig.PSEUDO_DIFFERENTIAL: "PSEUDO_DIFF",
}


def channel_path(device: str, name: str) -> str:
    """Physical channel for ``name`` on ``device``: ``("Dev1", "ai0") -> "Dev1/ai0"``.

    Digital lines get the device too (``"port0/line0" -> "Dev1/port0/line0"``). A name whose
    first part is a device (``"Dev2/ai3"``, ``"PXI1Slot2/ai0"``) is returned as is.
    """
    name = name.strip().lstrip("/")
    if not name:
        raise HardwareError(backend=_BACKEND, reason="empty channel name")
    first = name.split("/", 1)[0].lower()
    if "/" in name and not first.startswith(_LOCAL_PREFIXES):
        return name
    return f"{device}/{name}"


def channel_map(rig: RigConfig) -> dict[str, str | None]:
    """The rig's channels as NI-DAQmx physical channels (``force``, ``position``, ``command``,
    ``position_alarm``, ``failsafe``, ``heartbeat``)."""
    ch = rig.channels
    fs = rig.nidaq.failsafe
    hb = rig.nidaq.heartbeat
    return {
        "force": channel_path(ch.device, ch.force_ai),
        "position": channel_path(ch.device, ch.position_ai),
        "command": channel_path(ch.device, ch.command_ao),
        "position_alarm": channel_path(ch.device, ch.position_invalid_di) if ch.position_invalid_di else None,
        "failsafe": channel_path(ch.device, fs.line) if fs is not None else None,
        "heartbeat": channel_path(ch.device, hb.line) if hb is not None else None,
    }


def ao_limits_V(rig: RigConfig) -> tuple[float, float]:
    """The AO task's min and max, DAQ V: the amplifier's commandable interval over its gain.

    DAQmx refuses a write outside them, so a command past the amplifier's limits never
    reaches the amplifier even if the software clamp were wrong.
    """
    lo, hi = rig.output_range_V
    gain = rig.amplifier.gain
    return lo / gain, hi / gain

