# SCPI-style rate table: hierarchical headers (SOUR:RATE 12.5), queries end in "?" and answer one
# line ended by LF; settings answer nothing, and a refusal goes into the error queue read by
# SYST:ERR? ('<code>,"<text>"', 0 when empty, SCPI-99 codes). So that every setting's acceptance is
# known, the driver sends each one joined to the error query: "SOUR:RATE 12.5000;:SYST:ERR?".
name: scpi_table
description: Single-axis rate table, SCPI-style commands (SOUR:RATE 12.5, MEAS:RATE?), refusals in the SYST:ERR? queue
framing:
  terminator: "\n"
  line_end: "\n"
  prompt: null
  arg_separator: " "
  compound: ";"
  root: ":"
errors:
  style: queue
  format: '{code},"{text}"'
  no_error: {code: 0, text: No error}
  join: ";:"
  conditions:
    non_ascii: {code: -101, title: Invalid character}
    unknown_command: {code: -113, title: Undefined header}
    bad_argument: {code: -104, title: Data type error}
    out_of_range: {code: -222, title: Data out of range}
    faulted: {code: -200, title: Execution error}
    servo_off: {code: -221, title: Settings conflict}
status_bits: {servo_on: 1, moving: 2, at_rate: 4, fault: 8, watchdog_tripped: 16}
sim_identity: "GYROBENCH,SIM-RATE-TABLE-SCPI,{serial},1.0"
commands:
  identify:
    header: "*IDN?"
    reply: text
    doc: "identity: maker, model, serial, firmware"
  error:
    header: "SYST:ERR?"
    reply: text
    doc: oldest refusal in the error queue (and removes it); 0,"No error" when empty
  servo:
    header: "OUTP:STAT"
    args: [{name: enabled, type: bool, false_word: "OFF", true_word: "ON"}]
    doc: servo (drive output) off / on
  acceleration:
    header: "SOUR:ACC"
    args: [{name: dps2, type: float, format: ".4f", min: 0, min_open: true, max: 10000, units: "°/s²"}]
    doc: acceleration limit
  rate_mode:
    header: "SOUR:RATE"
    args: [{name: dps, type: float, format: ".4f", min: -10000, max: 10000, units: "°/s"}]
    doc: rate mode at a rate
  stop:
    header: "ABOR"
    doc: abort the motion, decelerate to rest
  rate:
    header: "MEAS:RATE?"
    reply: {kind: number, format: ".4f", units: "°/s"}
    doc: measured rate
  position:
    header: "MEAS:POS?"
    reply: {kind: number, format: ".4f", units: "°"}
    doc: position (0…360)
  status:
    header: "STAT:OPER:COND?"
    reply: integer
    doc: operation condition register (bits below)
  motion_complete:
    header: "SOUR:RATE:SETT?"
    args: [{name: tolerance_dps, type: float, format: ".4f", min: 0, max: 100, default: 0.01, units: "°/s"}]
    reply: {kind: bool, false_word: "0", true_word: "1"}
    doc: settled at the commanded rate within a tolerance
  clear_fault:
    header: "OUTP:PROT:CLE"
    doc: clear a drive fault (and a latched watchdog bit)
  watchdog:
    header: "SYST:COMM:WDOG"
    args: [{name: seconds, type: float, format: ".1f", min: 0, max: 86400, units: s}]
    doc: "communication watchdog: stop if no command for this long (0 = off)"
stop_sequence:
  - {command: stop}
