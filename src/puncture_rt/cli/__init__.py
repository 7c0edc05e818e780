"""puncture_rt.cli."""
