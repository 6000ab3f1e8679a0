"""Command line: ``python -m workbench <subcommand>`` (see :mod:`workbench.cli`)."""

import os
import sys

# One BLAS thread per worker process (they inherit this environment) unless the user chose
# otherwise: the sweeps run one worker per core, and multithreaded BLAS on busy cores made
# small SVDs 30-70x slower (tests/conftest.py).
for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from workbench.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
