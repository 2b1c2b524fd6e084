"""Temperature chamber over Modbus (RTU and TCP): register maps as data, driver, simulated double."""
