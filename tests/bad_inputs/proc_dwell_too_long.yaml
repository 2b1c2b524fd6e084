procedure: x
temperatures_c: [25]
soak: {duration: 1 min}
sweep: {rates_dps: [1], dwell: 99999999999 h}
