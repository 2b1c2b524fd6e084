procedure: x
temperatures_c: [25]
soak: {duration: 1 min}
sweep: {rates_dps: [1:30], dwell: 1 min}
