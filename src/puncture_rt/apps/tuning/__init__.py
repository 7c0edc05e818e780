"""Gain tuning: the paper's Note 4 staircases (stage 1), CMA-ES (stage 2), rig identification."""
