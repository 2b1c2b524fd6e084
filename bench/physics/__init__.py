"""The physics: the paper's gyro model, the thermal and table plant, and the effects beyond the paper."""
