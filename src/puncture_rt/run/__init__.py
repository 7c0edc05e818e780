"""The run driver, its typed summary and its clocks."""
