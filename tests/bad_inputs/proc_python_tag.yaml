procedure: !!python/name:os.system
temperatures_c: [25]
soak: {duration: 1 min}
sweep: {rates_dps: [1], dwell: 1 min}
