"""Typer commands; thin: parse, call the library, print."""

import os
import sys

# Cache bytecode even where PYTHONDONTWRITEBYTECODE is set (as pip and uv do at install time):
# otherwise every command recompiles torch, SB3 and the simulators from source.
sys.dont_write_bytecode = False

# numpy's OpenBLAS starts one thread per core, and on the small machines diam targets they spin
# against whatever else runs (a bench's workers, a training run): DIAM's 100k-trajectory solve ran
# several times slower with them (benchmarks/speed/results/blas_threads.md). torch uses its own
# BLAS and keeps --threads. A value the user set wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
