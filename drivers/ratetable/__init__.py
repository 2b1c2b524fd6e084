"""Single-axis rate table over serial.

A driver and a simulated double that both speak a declared command map (maps/*.yaml).
"""
