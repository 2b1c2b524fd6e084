"""Gyro calibration bench controller: procedures, engine, run store, physics and analysis."""

__version__ = "0.1.0"
