gyro:
  effects:
    saturation: {rail_mv: 0}
