"""Applications on top of runs: sweeps, tuning and the paper's reproduction."""
