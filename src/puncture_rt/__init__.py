"""puncture-rt: real-time impedance control for piezo-driven cell puncture."""

from __future__ import annotations

__all__ = ["__version__"]


def __getattr__(name: str) -> str:
    """``__version__``, looked up on first use (PEP 562).

    The installed distribution's metadata lookup scans ``sys.path`` (milliseconds): only
    a recording, the telemetry and ``--version`` need it, not every import of the package.
    """
    if name != "__version__":
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version

    try:
        value = version("puncture-rt")
    except PackageNotFoundError:  # running from a source tree without install
        value = "0.0.0+unknown"
    globals()["__version__"] = value
    return value
