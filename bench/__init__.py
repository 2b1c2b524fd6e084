"""Gyro calibration bench controller: procedures, engine, run store, physics and analysis."""

import os

__version__ = "0.1.0"

# One BLAS thread per process unless the user says otherwise. The analysis' matrices are small (thousands of
# rows by tens of columns), where OpenBLAS's extra threads spin more than they compute: the diagnosis of the
# docs' example took 17.7 s of CPU and 15.5 s of wall with the default threads, 5.3 s and 13.1 s with one
# (2 cores, load 5); and the report, lot and re-analysis commands already run one process per core. It takes
# effect where `bench` is imported before numpy, as the `bench` command does.
for _threads in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_threads, "1")
