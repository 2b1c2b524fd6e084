gyro: {noise_mv: -1}
