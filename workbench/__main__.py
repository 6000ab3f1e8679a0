"""Command line: ``python -m workbench <subcommand>`` (see :mod:`workbench.cli`)."""

import os
import sys

# One BLAS thread per process unless the user chose otherwise: the sweeps run one worker
# per core on small dense problems, where a multithreaded BLAS only competes for the cores.
for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from workbench.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
