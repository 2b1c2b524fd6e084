gyro:
  effects:
    warmup_transient: {amplitude_mv: 5, tau_s: 0}
