chamber: {transport: tcp, port: 502, map: ../../../../etc/passwd.yaml}
rate_table: {port: loop://}
daq: {port: loop://}
