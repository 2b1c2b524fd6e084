chamber:
  transport: tcp
  port: 502
  limits: {min_c: 50, max_c: 10}
rate_table: {port: loop://}
daq: {port: loop://}
