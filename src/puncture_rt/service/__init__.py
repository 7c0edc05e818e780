"""The real-time service: the shared-memory ring, the I/O process, ``run``."""
