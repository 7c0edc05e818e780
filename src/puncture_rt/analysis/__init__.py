"""Metrics (RMSE, MAX) and steady-state analysis (eqs. 5–7)."""
