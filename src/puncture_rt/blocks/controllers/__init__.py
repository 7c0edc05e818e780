"""The control laws and their shared building blocks, found by name in the registry (config.laws). Never imports the HAL."""

from puncture_rt.blocks.controllers.base import ControlOutput, Controller
from puncture_rt.blocks.controllers.laws import (ARETDIC, ARETDIC_I, ARTDIC, TDIC, ARETDIC_NoZdot, TdcController,
                                                 make_controller)
from puncture_rt.blocks.controllers.pid import PID, PidGains

__all__ = ["ARETDIC", "ARETDIC_I", "ARETDIC_NoZdot", "ARTDIC", "PID", "TDIC", "ControlOutput", "Controller", "PidGains",
           "TdcController", "make_controller"]
