"""puncture_rt.hal."""
