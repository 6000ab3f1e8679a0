"""PDE control problems defined symbolically with CasADi.

A :class:`Problem` is a frozen description of ``y' = f(y, u)`` with running cost
``g(y, u)``, output ``z = h(y)`` and discount ``lambda``; its compiled CasADi functions give
AD Jacobians, the linearization and the adjoint. :mod:`problems.fd` has the finite-difference
building blocks; the shipped problems are :func:`advection_diffusion` and :func:`burgers`
(the paper's examples), :func:`allen_cahn`, :func:`heat_2d` and the 2-D showcase
:func:`reaction_diffusion_2d`.
"""

from .fd import FIRST_DERIVATIVE_SCHEMES, Mesh1D, Mesh2D
from .library import (
    BURGERS_STENCILS,
    REACTIONS,
    advection_diffusion,
    allen_cahn,
    burgers,
    heat_2d,
    reaction_diffusion_2d,
)
from .problem import LinearSystem, Problem, ProblemFunctions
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
    "Problem", "ProblemFunctions", "LinearSystem", "Mesh1D", "Mesh2D",
    "FIRST_DERIVATIVE_SCHEMES", "BURGERS_STENCILS",
    "advection_diffusion", "burgers", "allen_cahn", "heat_2d", "reaction_diffusion_2d", "REACTIONS",
    "Trajectory", "Adjoint", "simulate", "adjoint", "discounted_cost",
    "euler_stability_limit", "problem_fingerprint", "StabilityWarning", "SIMULATION_METHODS",
]
