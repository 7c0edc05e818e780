"""puncture_rt.loop."""
