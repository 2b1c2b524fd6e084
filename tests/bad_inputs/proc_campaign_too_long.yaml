procedure: x
temperatures_c: {range: {start: -20, stop: 50, step: 0.1}}
soak: {duration: 168 h}
sweep: {rates_dps: [1], dwell: 1 min}
