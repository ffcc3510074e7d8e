"""Median ms per solver step at 642 / 2562 / 10242 vertices: exactly ``cellenv bench step``.

    OPENBLAS_NUM_THREADS=1 python examples/bench_step.py [--levels 3 4 5] [--repeats 200] [--json] ...

Every flag is ``cellenv bench step``'s (``python examples/bench_step.py --help`` lists them);
``--levels 2 --repeats 5`` is a seconds-long smoke run.
"""
import os
import sys

for var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(var, "1")

from cellenv.cli import main as cellenv_main  # noqa: E402

if __name__ == "__main__":
    sys.exit(cellenv_main(["bench", "step", *sys.argv[1:]]))
