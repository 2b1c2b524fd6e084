"""Across runs and benches: the lot database, SPC charts and re-analysis at scale (docs/lot.md).

``db`` (the DuckDB file and `bench lot add`), ``records`` (what a row holds, read from a run store),
``work`` (one run store analysed, in whichever process), ``reanalyse`` (the executors: local
processes or Dask), ``spc`` (I-MR charts and Nelson's rules), ``report`` (`bench lot report`),
``parquet`` (a recording as Parquet).
"""
