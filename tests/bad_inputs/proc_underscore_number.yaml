procedure: x
temperatures_c: [25]
soak: {duration: 1 min}
sample_rate_hz: 1_000
sweep: {rates_dps: [1], dwell: 1 min}
