"""Model order reduction: bases, Petrov-Galerkin projection, reduced domain (stage 2)."""

from .basis import BASIS_METHODS, Basis
from .pod import ADJOINT_SNAPSHOTS, pod, pod_adjoint, pod_from_snapshots, snapshot_trajectory
from .solvers import BACKENDS, has_slycot, psd_factor, solve_care, solve_lyapunov
