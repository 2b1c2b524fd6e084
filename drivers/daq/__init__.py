"""Two-channel DAQ box (the paper's DAS) over a serial line: protocol, driver, simulated double."""
