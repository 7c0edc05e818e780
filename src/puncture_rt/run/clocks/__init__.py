"""The clocks that drive a tick: lockstep, replay and fixed rate."""
