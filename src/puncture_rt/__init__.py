"""puncture-rt: real-time impedance control for piezo-driven cell puncture."""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("puncture-rt")
except PackageNotFoundError:  # running from a source tree without install
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
