chamber: {transport: tcp, port: 502}
rate_table: {port: loop://}
