"""The one compiled tick, composed from blocks and a HAL backend."""
