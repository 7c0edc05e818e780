"""One source for every hot equation: numba's JIT, the ahead-of-time module, or Python."""
