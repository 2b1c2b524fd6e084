"""Single-axis rate table, Aerosmith-style ASCII over serial: driver and simulated double."""
