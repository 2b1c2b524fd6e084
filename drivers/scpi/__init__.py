"""SCPI instruments over PyVISA: a scanning DAQ/DMM (DAQ970A style) and a DC supply (E36xx style), with doubles."""
