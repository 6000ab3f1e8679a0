"""Model order reduction: bases, Petrov-Galerkin projection, reduced domain (stage 2)."""

from .balanced import (
    OBSERVATIONS,
    Gramians,
    balanced_truncation,
    balanced_truncation_from_matrices,
    gramians,
)
from .basis import BASIS_METHODS, Basis
from .pod import ADJOINT_SNAPSHOTS, pod, pod_adjoint, pod_from_snapshots, snapshot_trajectory
from .riccati import LQRResult, lqr, riccati_basis, riccati_basis_from_matrices
from .solvers import BACKENDS, has_slycot, psd_factor, solve_care, solve_lyapunov
