procedure: x
sample_rate_hz: 1000
temperatures_c: [25]
soak: {duration: 1 min}
sweep: {rates_dps: [1], dwell: 168 h}
