"""puncture_rt.replay."""
