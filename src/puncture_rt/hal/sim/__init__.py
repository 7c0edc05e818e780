"""puncture_rt.hal.sim: the simulated rig (plant physics and the virtual DAQ)."""

from puncture_rt.hal.sim.daq import SimDaq
from puncture_rt.hal.sim.physics import Plant

__all__ = ["Plant", "SimDaq"]
