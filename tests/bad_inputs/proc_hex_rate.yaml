procedure: x
temperatures_c: [25]
soak: {duration: 1 min}
sample_rate_hz: 0x10
sweep: {rates_dps: [1], dwell: 1 min}
