chamber: {transport: tcp, port: 70000}
rate_table: {port: loop://}
daq: {port: loop://}
