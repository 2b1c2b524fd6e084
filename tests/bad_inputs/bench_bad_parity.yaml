chamber: {transport: tcp, port: 502, parity: X}
rate_table: {port: loop://}
daq: {port: loop://}
