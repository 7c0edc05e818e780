"""The nidaqmx package: its import and version check, its errors as one line, its late warnings hidden."""

from __future__ import annotations

import importlib
import importlib.metadata
import warnings
from typing import Any

from puncture_rt.core.errors import DaqError, DaqNotFoundError, HardwareError

_BACKEND = "nidaq"

#: nidaqmx-python versions this backend was checked against (it uses ``Task._handle``,
#: ``Task._interpreter`` and ``nidaqmx._lib.lib_importer``, which are private).
SUPPORTED_NIDAQMX = ((1, 0), (1, 8))

#: late warnings the read/write calls return under ConvLateErrorsToWarnings; counted by the wait,
#: so nidaqmx's warnings.warn must not print them from the loop thread
_LATE_WARNING_RE = r"\s*Warning (209800|209801|209802) occurred"


def _one_line(exc: BaseException) -> str:
    for line in str(exc).strip().splitlines():
        if line.strip() and not line.strip().startswith("Status Code"):
            return line.strip()
    return type(exc).__name__


def import_nidaqmx() -> Any:
    """The nidaqmx module, when installed at a :data:`SUPPORTED_NIDAQMX` version (else HardwareError)."""
    try:
        nidaqmx = importlib.import_module("nidaqmx")
    except ImportError:
        raise HardwareError(backend=_BACKEND, reason="the 'nidaqmx' package is not installed "
                                                     "(pip install 'puncture-rt[nidaq]', and the NI-DAQmx driver)") from None
    try:
        version = importlib.metadata.version("nidaqmx")
    except importlib.metadata.PackageNotFoundError:
        version = str(getattr(nidaqmx, "__version__", "0"))
    parts = tuple(int(p) for p in (version.split(".") + ["0"])[:2] if p.isdigit())
    lo, hi = SUPPORTED_NIDAQMX
    if len(parts) != 2 or not lo <= parts < hi:
        raise HardwareError(backend=_BACKEND, reason=f"nidaqmx {version} is not supported "
                                                     f"(need >={lo[0]}.{lo[1]},<{hi[0]}.{hi[1]})")
    return nidaqmx


def daq_error(exc: BaseException, *, device: str = "", task: str = "", channel: str = "",
              why: str = "") -> HardwareError:
    """Any failure of a DAQmx call as one line: status code, device, task and channel (``why`` first)."""
    if isinstance(exc, HardwareError):
        return exc
    errors_mod = importlib.import_module("nidaqmx.errors")
    if isinstance(exc, errors_mod.DaqNotFoundError):
        return DaqNotFoundError(backend=_BACKEND, reason="the NI-DAQmx driver is not installed (nidaqmx found "
                                                         "no NI-DAQmx C library; python -m nidaqmx installdriver)")
    code = getattr(exc, "error_code", None)
    reason = f"{why}: {_one_line(exc)}" if why else _one_line(exc)
    return DaqError(backend=_BACKEND, reason=reason, code=int(code) if code is not None else None,
                    device=device, task=task, channel=channel)



def hide_late_warnings() -> Any:
    """Hide the late warnings (counted by the wait); returns the filter entry for :func:`show_late_warnings`."""
    warnings.filterwarnings("ignore", message=_LATE_WARNING_RE,
                            category=importlib.import_module("nidaqmx.errors").DaqWarning)
    return warnings.filters[0]


def show_late_warnings(entry: Any) -> None:
    """Remove the filter entry :func:`hide_late_warnings` returned (gone already: nothing to do)."""
    filters: list[Any] = warnings.filters  # type: ignore[assignment]  # a list at runtime
    try:
        filters.remove(entry)
    except ValueError:  # someone reset the filters meanwhile: nothing of ours is left
        return
    mutated = getattr(warnings, "_filters_mutated", None)
    if mutated is not None:  # invalidate the warnings module's cache, as filterwarnings does
        mutated()
