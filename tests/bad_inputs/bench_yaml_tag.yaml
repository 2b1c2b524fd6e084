chamber: {transport: tcp, port: 502}
rate_table: {port: !!python/object/apply:os.system [ls]}
daq: {port: loop://}
