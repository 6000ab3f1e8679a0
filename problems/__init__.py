"""PDE control problems defined symbolically with CasADi.

A :class:`Problem` is a frozen description of ``y' = f(y, u)`` with running cost
``g(y, u)``, output ``z = h(y)`` and discount ``lambda``; its compiled CasADi functions give
AD Jacobians, the linearization and the adjoint. :mod:`problems.fd` has the finite-difference
building blocks; the shipped problems are :func:`advection_diffusion` and :func:`burgers`
(the paper's examples), :func:`allen_cahn`, :func:`heat_2d` and the 2-D showcase
:func:`reaction_diffusion_2d`; :mod:`problems.fem` has finite elements on triangles
(scikit-fem; problems ``M y' = f`` with a mass matrix, e.g. :func:`allen_cahn_lshape`). A
problem may declare parameters (:class:`Parameter`,
:mod:`problems.parametric`; e.g. :func:`parametric_burgers`).

``import problems`` is cheap: the names load on first use, so that
:mod:`problems.container` (the NumPy-only serializer that :mod:`hjb` uses too) imports
without CasADi.
"""

from __future__ import annotations

import importlib
from typing import Any

#: Where each public name lives (module of this package).
_WHERE = {
    **dict.fromkeys(("BOUNDARY_KINDS", "FIRST_DERIVATIVE_SCHEMES", "Boundary", "Mesh1D",
                     "Mesh2D"), "fd"),
    **dict.fromkeys(("load", "save", "problem_state", "problem_from_state", "encode_function",
                     "decode_function", "mesh_to_json", "mesh_from_json"), "io"),
    **dict.fromkeys(("FastCall",), "integrators"),
    **dict.fromkeys(("SPLIT_MIN_N", "split_of"), "splitting"),
    **dict.fromkeys(("BURGERS_STENCILS", "REACTIONS", "advection_diffusion", "allen_cahn",
                     "allen_cahn_lshape",
                     "burgers", "heat_2d", "reaction_diffusion_2d"), "library"),
    **dict.fromkeys(("FESpace", "BoundaryPart", "fem_problem"), "fem"),
    **dict.fromkeys(("Parameter", "parametric_burgers", "parameter_values"), "parametric"),
    **dict.fromkeys(("SPARSE_MIN_N", "LowRankSymmetric", "LinearSystem", "Problem",
                     "ProblemFunctions", "check_mass", "mass_diagonal",
                     "mass_solver"), "problem"),
    **dict.fromkeys(("SIMULATION_METHODS", "Adjoint", "StabilityWarning", "Trajectory",
                     "adjoint", "discounted_cost", "euler_stability_limit",
                     "problem_fingerprint", "simulate", "euler_step_limit", "tolerances",
                     "SCALE_MIN_N"), "simulation"),
    **dict.fromkeys(("check_choice", "real_array", "replace_file", "replace_text",
                     "one_blas_thread"), "container"),
}
_SUBMODULES = ("container", "fd", "fem", "integrators", "io", "library", "parametric", "problem", "safeload",
               "simulation")

__all__ = [
    "Problem",
    "Parameter",
    "parametric_burgers",
    "Mesh1D",
    "Mesh2D",
    "advection_diffusion",
    "burgers",
    "allen_cahn",
    "allen_cahn_lshape",
    "FESpace",
    "BoundaryPart",
    "fem_problem",
    "heat_2d",
    "reaction_diffusion_2d",
    "simulate",
    "adjoint",
    "Trajectory",
    "euler_stability_limit",
    "StabilityWarning",
    "Boundary",
    "SPARSE_MIN_N",
    "save",
    "load",
    "problem_fingerprint",
    "tolerances",
    "SCALE_MIN_N",
]


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        value = getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module 'problems' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE) | set(_SUBMODULES))
