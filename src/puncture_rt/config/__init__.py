"""Run and rig configuration: pydantic models, TOML loading, one-line errors."""

from puncture_rt.config.controller import ControllerName, Environment, Gains, Impedance
from puncture_rt.config.loading import LoadedConfig, load_rig, load_run, resolve
from puncture_rt.config.rig import Backend, RigConfig
from puncture_rt.config.run import RunConfig

__all__ = [
    "Backend", "ControllerName", "Environment", "Gains", "Impedance", "LoadedConfig",
    "RigConfig", "RunConfig", "load_rig", "load_run", "resolve",
]
