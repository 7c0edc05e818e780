"""The paper's figures and tables on the simulated rig, in one command (``puncture-rt reproduce``).

:mod:`~puncture_rt.apps.reproduction.jobs` defines and runs the lockstep runs,
:mod:`~puncture_rt.apps.reproduction.report` aggregates them over seeds and writes
docs/reproduction.md, and :mod:`~puncture_rt.apps.reproduction.figures` draws the PNGs.
"""

from puncture_rt.apps.reproduction.driver import ReproduceOptions, reproduce

__all__ = ["ReproduceOptions", "reproduce"]
