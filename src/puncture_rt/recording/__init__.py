"""puncture_rt.recording."""
