chamber: {transport: tcp, port: 502, safe_setpoint_c: 200}
rate_table: {port: loop://}
daq: {port: loop://}
