"""Test-session setup shared by every test file.

`make test` runs two pytest-xdist workers on a two-core machine. Each computes on one
thread: with numpy's OpenBLAS and torch's OpenMP each starting a thread per core, the two
workers' four threads wait on each other (a vector norm in the diagnosis fits took 1 ms
instead of 32 us). Set here, before the tests import torch, and applied to the libraries
already loaded by pytest's plugins; a variable the caller set is kept.
"""
import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from threadpoolctl import threadpool_limits  # noqa: E402

threadpool_limits(limits=int(os.environ["OMP_NUM_THREADS"]))
