procedure: x
table: {acceleration_dps2: 0.01}
temperatures_c: [25]
soak: {duration: 1 min}
sweep: {rates_dps: [0, 300], dwell: 1 min}
