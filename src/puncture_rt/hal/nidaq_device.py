"""The NI device against the rig, checked at open: present, AI terminal configuration, ranges, HWTSP."""

from __future__ import annotations

from typing import Any

from puncture_rt.config.rig import RigConfig, TerminalConfig
from puncture_rt.core.errors import DaqError
from puncture_rt.hal import _nidaq_c as C
from puncture_rt.hal.nidaq_channels import FAMILY_TERMINALS, NI_TERMINAL

_BACKEND = "nidaq"


def check_device(nidaqmx: Any, rig: RigConfig, channels: dict[str, str | None]) -> str:
    """Device present, terminal configuration and ranges valid; returns why it cannot do HWTSP
    ("" when its sample modes include it). Raises DaqError naming the device (and channel)."""
    device = rig.channels.device
    names = list(nidaqmx.system.System.local().devices.device_names)
    if device not in names:
        raise DaqError(backend=_BACKEND, reason=f"device {device!r} not found (devices: {', '.join(names) or 'none'})")
    dev = nidaqmx.system.Device(device)
    product = str(dev.product_type)
    _check_terminal(nidaqmx, rig, channels, dev, product)
    _check_ranges(rig, dev, product)
    try:
        ai_modes = {m.value for m in dev.ai_samp_modes}
        ao_modes = {m.value for m in dev.ao_samp_modes}
    except Exception:  # noqa: BLE001 - an older driver without these properties: the commit decides
        return ""
    missing = [k for k, modes in (("AI", ai_modes), ("AO", ao_modes)) if C.HWTSP not in modes]
    if not missing:
        return ""
    return (f"device {device!r} ({product}) has no hardware-timed single point on "
            f"{'/'.join(missing)}; use a PCIe/PXIe X-series (or PCI/PXI M-series) board")


def _check_terminal(nidaqmx: Any, rig: RigConfig, channels: dict[str, str | None], dev: Any, product: str) -> None:
    """The rig's AI terminal configuration is one the device (else its family) accepts."""
    term = rig.channels.ai_terminal
    if term is TerminalConfig.DEFAULT:
        return
    want = NI_TERMINAL[term]
    for key in ("force", "position"):
        phys = str(channels[key])
        try:
            allowed = {m.name for m in nidaqmx.system.PhysicalChannel(phys).ai_term_cfgs}
        except Exception:  # noqa: BLE001 - no answer from the device: the family table decides
            try:
                category = int(dev.product_category.value)
            except Exception:  # noqa: BLE001 - unknown family: DAQmx decides at commit
                return
            family = FAMILY_TERMINALS.get(category)
            allowed = {NI_TERMINAL[t] for t in family} if family is not None else {want}
        if want not in allowed:
            raise DaqError(backend=_BACKEND, device=rig.channels.device, channel=phys,
                           reason=f"channels.ai_terminal = {term.value!r} is not supported by {product} "
                                  f"(it accepts {', '.join(sorted(allowed)).lower()})")


def _check_ranges(rig: RigConfig, dev: Any, product: str) -> None:
    """channels.ai_range_V / ao_range_V within the device's largest AI / AO range."""
    ch = rig.channels
    for what, field, value, attr in (("AI", "ai_range_V", ch.ai_range_V, "ai_voltage_rngs"),
                                     ("AO", "ao_range_V", ch.ao_range_V, "ao_voltage_rngs")):
        try:
            ranges = [abs(float(v)) for v in getattr(dev, attr)]
        except Exception:  # noqa: BLE001 - no answer: DAQmx refuses a bad range at commit
            continue
        if ranges and value > max(ranges) + 1e-9:
            raise DaqError(backend=_BACKEND, device=ch.device,
                           reason=f"channels.{field} = ±{value:g} V exceeds {product}'s largest {what} "
                                  f"range ±{max(ranges):g} V")
