chamber: {transport: tcp, port: 502, baud: 9600}
rate_table: {port: loop://}
daq: {port: loop://}
