gyro:
  effects:
    flux_capacitor: {gain: 1}
