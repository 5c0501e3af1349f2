"""Test-wide settings: one BLAS thread, so small dense solves stay fast on a loaded 2-core box."""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
