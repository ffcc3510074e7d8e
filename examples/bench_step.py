"""Median ms per solver step at 642 / 2562 / 10242 vertices (same as ``cellenv bench step``).

    OPENBLAS_NUM_THREADS=1 python examples/bench_step.py
"""
import os

for var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(var, "1")

from cellenv.bench import bench_step  # noqa: E402

if __name__ == "__main__":
    bench_step()
