faults:
  events:
    - {at: 1 h, kind: gremlins}
