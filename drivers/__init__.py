"""Instrument drivers, each with its simulated double beside it."""
