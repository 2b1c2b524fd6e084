"""Calibration analysis: dwell extraction, Kalman preprocessing, fits, compensation, IEEE-1431 figures."""
