procedure: x
temperatures_c: 'twenty-five'
soak: {duration: 1 min}
sweep: {rates_dps: [1], dwell: 1 min}
