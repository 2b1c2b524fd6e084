chamber: {transport: tcp, port: 502}
rate_table: {port: "loop://", watchdog: 20 s}
daq: {port: "loop://"}
