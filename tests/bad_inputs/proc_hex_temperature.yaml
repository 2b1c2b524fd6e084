procedure: x
temperatures_c: [0x19, 30]
soak: {duration: 1 min}
sweep: {rates_dps: [1], dwell: 1 min}
