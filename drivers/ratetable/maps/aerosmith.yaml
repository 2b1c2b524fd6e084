# Aerosmith-style ASCII rate table: each command is a three-letter mnemonic followed directly by its
# value and CR LF; the controller answers an optional value line, then the prompt ">". A refusal is
# answered in place of the value: "?<code> <text>", then the prompt.
name: aerosmith
description: Single-axis rate table, Aerosmith-style ASCII mnemonics (CMD<value>, prompt ">")
framing:
  terminator: "\r\n"
  line_end: "\r\n"
  prompt: ">"
  arg_separator: ""
errors:
  style: inline
  format: "?{code} {text}"
  conditions:
    non_ascii: {code: 1}
    unknown_command: {code: 2}
    bad_argument: {code: 3}
    out_of_range: {code: 4}
    faulted: {code: 5}
    servo_off: {code: 6}
status_bits: {servo_on: 1, moving: 2, at_rate: 4, fault: 8, watchdog_tripped: 16}
sim_identity: "SIM-RATE-TABLE 1-axis,fw=1.0,sn={serial}"
commands:
  identify:
    header: VER
    reply: text
    doc: identity (ours; used by `bench check`)
  servo:
    header: SRV
    args: [{name: enabled, type: bool, false_word: "0", true_word: "1"}]
    doc: servo off / on
  acceleration:
    header: ACL
    args: [{name: dps2, type: float, format: ".4f", min: 0, min_open: true, max: 10000, units: "°/s²"}]
    doc: acceleration limit
  rate_mode:
    header: JOG
    args: [{name: dps, type: float, format: ".4f", min: -10000, max: 10000, units: "°/s"}]
    doc: rate mode at a rate
  stop:
    header: STO
    doc: decelerate to rest
  rate:
    header: PVE
    reply: {kind: number, format: ".4f", units: "°/s"}
    doc: measured rate
  position:
    header: PPO
    reply: {kind: number, format: ".4f", units: "°"}
    doc: position (0…360)
  status:
    header: STA
    reply: integer
    doc: status word (bits below)
  motion_complete:
    header: MCO
    args: [{name: tolerance_dps, type: float, format: ".4f", min: 0, max: 100, default: 0.01, units: "°/s"}]
    reply: {kind: bool, false_word: "0", true_word: "1"}
    doc: motion complete within a tolerance
  clear_fault:
    header: CLR
    doc: clear a fault (and a latched watchdog bit)
  watchdog:
    header: WDT
    args: [{name: seconds, type: float, format: ".1f", min: 0, max: 86400, units: s}]
    doc: "controller-side watchdog: stop if no command for this long (0 = off)"
stop_sequence:
  - {command: stop}
