"""Reference trajectories and phase sequences."""
