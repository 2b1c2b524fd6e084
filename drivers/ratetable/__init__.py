"""Single-axis rate table over serial: a driver and a simulated double that both speak a declared command map (maps/*.yaml)."""
