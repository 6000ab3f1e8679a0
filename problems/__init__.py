"""PDE control problems defined symbolically with CasADi.

A :class:`Problem` is a frozen description of ``y' = f(y, u)`` with running cost
``g(y, u)``, output ``z = h(y)`` and discount ``lambda``; its compiled CasADi functions give
AD Jacobians, the linearization and the adjoint. :mod:`problems.fd` has the finite-difference
building blocks; the shipped problems are :func:`advection_diffusion` and :func:`burgers`
(the paper's examples), :func:`allen_cahn`, :func:`heat_2d` and the 2-D showcase
:func:`reaction_diffusion_2d`. A problem may declare parameters (:class:`Parameter`,
:mod:`problems.parametric`; e.g. :func:`parametric_burgers`).
"""

from .fd import BOUNDARY_KINDS, FIRST_DERIVATIVE_SCHEMES, Boundary, Mesh1D, Mesh2D
from .io import load, save
from .library import (
    BURGERS_STENCILS,
    REACTIONS,
    advection_diffusion,
    allen_cahn,
    burgers,
    heat_2d,
    reaction_diffusion_2d,
)
from .parametric import Parameter, parametric_burgers
from .problem import SPARSE_MIN_N, LowRankSymmetric, LinearSystem, Problem, ProblemFunctions
from .simulate import (
    SIMULATION_METHODS,
    Adjoint,
    StabilityWarning,
    Trajectory,
    adjoint,
    discounted_cost,
    euler_stability_limit,
    problem_fingerprint,
    simulate,
)

__all__ = [
    "Problem",
    "Parameter",
    "parametric_burgers",
    "Mesh1D",
    "Mesh2D",
    "advection_diffusion",
    "burgers",
    "allen_cahn",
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
]
