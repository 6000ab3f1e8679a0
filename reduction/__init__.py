"""Model order reduction: bases, Petrov-Galerkin projection, reduced domain (stage 2).

``problems`` (full CasADi model) -> **reduction** -> ``hjb``. A :class:`Basis` holds ``V``
and ``W`` (n x l, ``W'V = I``) and the numbers that rank its vectors; the four methods of
the paper build one from a problem (or from plain arrays):

* :func:`pod` / :func:`pod_from_snapshots`: POD of state snapshots (``u = sin t``);
* :func:`pod_adjoint`: POD of adjoint snapshots along the same run;
* :func:`balanced_truncation` / :func:`balanced_truncation_from_matrices`: square-root BT;
* :func:`riccati_basis` / :func:`riccati_basis_from_matrices`: eigenvectors of the LQR P;
* :func:`greedy_riccati_basis` (beyond the paper): Riccati factors of several linearization
  points chosen where an error indicator is largest, compressed by an SVD;
* :func:`parametric_basis`: one basis over a parameter sample of a parametric problem
  (:mod:`problems.parametric`); :func:`project` keeps its parameters as reduced coordinates.

:func:`project` gives the reduced problem (again a :class:`problems.Problem`) with fast NumPy
callables for the HJB: polynomial terms projected exactly, the others hyper-reduced by DEIM
(:func:`deim_basis`); :func:`reduced_box` the HJB domain Theta_l; :func:`lqr` the discounted
LQR (shift ``A - (lambda/2) I``); :func:`projection_errors` the reduced-ARE oracle;
:func:`reduced_lqr_abscissa` whether a reduced linear law stabilizes the full linearization.

Large models: ``balanced_truncation``, ``riccati_basis`` and ``lqr`` take
``solver='auto' | 'dense' | 'lowrank'``; from ``n = problems.problem.SPARSE_MIN_N`` on, the
default uses a sparse linearization and pyMOR's low-rank ADI / RADI solvers (settings in
:class:`LowRankOptions`; a solve that does not converge raises :class:`NotConvergedError`).
"""

from .balanced import (
    OBSERVATIONS,
    Gramians,
    balanced_truncation,
    balanced_truncation_from_matrices,
    gramians,
)
from .basis import BASIS_METHODS, Basis
from .box import BOX_METHODS, BoxWarning, box_from_states, cube_samples, reduced_box
from .errors import ProjectionErrors, projection_errors, reduced_lqr
from .greedy import GreedySettings, greedy_riccati_basis
from .parametric import FixedParameter, augmented_basis, parametric_basis
from .io import load, save
from .methods import compute_basis
from .pod import ADJOINT_SNAPSHOTS, pod, pod_adjoint, pod_from_snapshots, snapshot_trajectory
from .deim import DEIMBasis, DEIMTerm, deim_basis
from .polynomial import PolynomialMap, polynomial_form
from .projection import STRUCTURES, ReducedModel, project
from .riccati import LQRResult, lqr, riccati_basis, riccati_basis_from_matrices
from .stability import Abscissa, reduced_lqr_abscissa
from .solvers import (
    BACKENDS,
    LowRankOptions,
    NotConvergedError,
    has_slycot,
    psd_factor,
    solve_care,
    solve_lyapunov,
)

__all__ = [
    "Basis",
    "compute_basis",
    "pod",
    "pod_adjoint",
    "pod_from_snapshots",
    "snapshot_trajectory",
    "balanced_truncation",
    "balanced_truncation_from_matrices",
    "riccati_basis",
    "riccati_basis_from_matrices",
    "greedy_riccati_basis",
    "GreedySettings",
    "parametric_basis",
    "augmented_basis",
    "FixedParameter",
    "lqr",
    "LQRResult",
    "project",
    "ReducedModel",
    "reduced_box",
    "BoxWarning",
    "box_from_states",
    "cube_samples",
    "projection_errors",
    "reduced_lqr",
    "reduced_lqr_abscissa",
    "Abscissa",
    "deim_basis",
    "save",
    "load",
    "LowRankOptions",
    "NotConvergedError",
]
