"""The paper's four controllers and their shared building blocks. Never imports the HAL."""

from puncture_rt.blocks.controllers.base import ControlOutput, Controller
from puncture_rt.blocks.controllers.laws import ARETDIC, ARETDIC_I, ARTDIC, TDIC, ARETDIC_NoZdot, make_controller

__all__ = ["ARETDIC", "ARETDIC_I", "ARETDIC_NoZdot", "ARTDIC", "TDIC", "ControlOutput", "Controller", "make_controller"]
