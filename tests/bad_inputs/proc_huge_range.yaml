procedure: x
temperatures_c: {range: {start: -20, stop: 50, step: 0.01}}
soak: {duration: 1 min}
sweep: {rates_dps: {range: {start: -48, stop: 48, step: 0.01}}, dwell: 1 min}
