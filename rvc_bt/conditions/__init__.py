"""Built-in conditions: one per file, each reading a detector or the device state (entry points)."""
