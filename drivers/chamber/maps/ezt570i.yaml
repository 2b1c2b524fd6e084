# Cincinnati Sub-Zero EZT-570i register map (loop 1). Signed 16-bit tenths of a degree.
# The manual asks for at least 203 ms between messages.
name: ezt570i
description: Cincinnati Sub-Zero EZT-570i touch-screen controller
default_unit: 1
min_message_gap_s: 0.203
identify: [operating_mode, profile_control]
registers:
  operating_mode:  {address: 0, type: uint16, scale: 1, units: code, access: rw, doc: "0 off, 1 on", values: {0: "off", 1: "on"}}
  profile_control: {address: 24, type: uint16, scale: 1, units: code, access: rw, doc: "0 stop, 2 hold, 4 run/resume",
                    values: {0: stop, 2: hold, 4: run}}
  alarm_ack:       {address: 54, type: uint16, scale: 1, units: code, access: rw, doc: "write 1 to acknowledge alarms"}
  alarm_status_57: {address: 57, type: uint16, scale: 1, units: bits, access: r, doc: "bit 9 door open, bit 12 E-stop, bit 13 power failure",
                    bits: {9: door_open, 12: e_stop, 13: power_failure}}
  setpoint:        {address: 60, type: int16, scale: 0.1, units: temperature, access: rw, doc: "loop 1 setpoint",
                    limits: [-70.0, 180.0]}
  process_value:   {address: 61, type: int16, scale: 0.1, units: temperature, access: r, doc: "loop 1 process value"}
roles:
  temperature: process_value
  setpoint: setpoint
  status: profile_control
  alarms: alarm_status_57
stop_sequence:
  - {register: profile_control, value: 0}
