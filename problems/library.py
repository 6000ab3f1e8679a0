"""The shipped problems: the paper's two examples and two more that exercise the API.

Every problem takes its parameters as keywords with the paper's values as defaults; the
mesh size is ``n`` and the discount is ``discount`` throughout. ``allen_cahn`` and
``heat_2d`` are written only with the public API, the way a user defines a new problem.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from .container import check_choice, positive_number
from .fd import Mesh1D, Mesh2D
from .problem import Problem

__all__ = [
    "advection_diffusion", "burgers", "allen_cahn", "heat_2d", "reaction_diffusion_2d",
    "BURGERS_STENCILS", "REACTIONS",
]

BURGERS_STENCILS = ("conservative", "advective", "skew", "upwind")
#: Reaction terms of :func:`reaction_diffusion_2d`.
REACTIONS = ("cubic", "exp")

#: Largest state dimension a shipped problem is built with: its CasADi expressions take about
#: ``BYTES_PER_STATE`` each (3.8-6 kB measured for heat_2d at 1,600-6,400 states), so 10^6
#: states need about 4 GB before any solve.
MAX_STATES = 10**6
BYTES_PER_STATE = 4e3


def _check_states(name: str, mesh: Any, hint: str) -> None:
    """Refuse, with the memory estimate, a mesh whose problem would not fit (before CasADi
    allocates the expressions)."""
    if mesh.n > MAX_STATES:
        raise ValueError(
            f"{name}: {mesh.n:,} states (over MAX_STATES={MAX_STATES:,}); building the CasADi "
            f"expressions needs about {mesh.n * BYTES_PER_STATE / 1e9:.3g} GB; {hint}")


def _check_diffusion(nu: float) -> float:
    """The diffusion coefficient must be positive: ``nu <= 0`` makes the PDE ill-posed
    (backward heat equation) or purely hyperbolic, which these central stencils do not
    discretize stably."""
    return positive_number("nu", nu, why="it is the diffusion coefficient, and nu <= 0 gives an "
                           "ill-posed (backward) or undamped PDE; pass e.g. nu=0.2")



def advection_diffusion(
    n: int = 61,
    *,
    nu: float = 0.2,
    velocity: float = 2.0,
    domain: tuple[float, float] = (-1.0, 1.0),
    control_region: tuple[float, float] = (-0.5, -0.1),
    output_region: tuple[float, float] = (0.1, 0.6),
    output_weight: float = 20.0,
    control_weight: float = 0.1,
    discount: float = 0.0,
    control_bounds: tuple[float, float] = (-2.0, 2.0),
) -> Problem:
    """The paper's linear example ``w_t - nu w_xx + velocity w_x = 1_{control_region} u``.

    Upwind differences for the advection, homogeneous Dirichlet boundaries, output
    ``z = mean of w over output_region``, cost ``output_weight z^2 + control_weight u^2``
    (``Q = 20 C'C``, ``R = 0.1``), no discount. ``control_bounds`` is the HJB control set's
    range ([-2, 2] in the paper); simulation does not clip.

    Initial state ``'figure'``: ``0.2`` on ``(-0.8, -0.6)`` (the paper's Figure 1).
    """
    nu = _check_diffusion(nu)
    mesh = Mesh1D.dirichlet(*domain, n)
    _check_states(f"advection_diffusion(n={n})", mesh, f"pass n <= {MAX_STATES:,}")
    w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
    c = mesh.average_weights(*output_region)
    z = c @ w
    rhs = nu * (mesh.second_derivative() @ w) - velocity * (mesh.upwind_derivative(velocity) @ w)
    rhs = rhs + mesh.indicator(*control_region) * u
    x = mesh.x
    return Problem(
        state=w, control=u, rhs=rhs, cost=output_weight * z**2 + control_weight * u**2,
        output=z, discount=discount, control_bounds=control_bounds,
        name="advection_diffusion", mesh=mesh,
        initial_states={"figure": 0.2 * ((x > -0.8) & (x < -0.6))},
    )


def _burgers_term(mesh: Mesh1D, w, stencil: str):
    """Discrete ``w w_x`` (all stencils quadratic in ``w``)."""
    check_choice("stencil", stencil, BURGERS_STENCILS)
    central = mesh.first_derivative(scheme="central")
    if stencil == "conservative":  # (w^2/2)_x, central: (w_{i+1}^2 - w_{i-1}^2) / (4h)
        return 0.5 * (central @ (w * w))
    if stencil == "advective":  # w_i (w_{i+1} - w_{i-1}) / (2h)
        return w * (central @ w)
    if stencil == "skew":  # 2/3 conservative + 1/3 advective: sum_i w_i N_i(w) = 0
        return (central @ (w * w)) / 3 + w * (central @ w) / 3
    return w * (mesh.first_derivative(scheme="backward") @ w)  # upwind for w >= 0


def burgers(
    n: int = 61,
    *,
    nu: float = 0.2,
    coefficient: float = 5.0,
    stencil: str = "conservative",
    domain: tuple[float, float] = (-1.0, 1.0),
    control_region: tuple[float, float] = (-0.7, -0.5),
    output_weight: float = 100.0,
    control_weight: float = 0.1,
    discount: float = 1.0,
    control_bounds: tuple[float, float] = (-5.0, 5.0),
) -> Problem:
    """The paper's viscous Burgers example ``w_t - nu w_xx + coefficient w w_x = 1_omega u``.

    Output ``z = int w dx`` over the domain, cost ``output_weight z^2 + control_weight u^2``,
    discount 1, control set range [-5, 5].

    ``stencil`` discretizes ``w w_x``; all choices are quadratic in ``w``:

    * ``'conservative'`` (default): ``(w_{i+1}^2 - w_{i-1}^2) / (4h)``, central differences of
      the flux ``w^2/2``. Second order, conservative, smooth (no sign switch, so AD Jacobians
      and the exact quadratic projection apply), and stable without upwinding here: the cell
      Peclet number ``coefficient |w| h / (2 nu)`` is about 0.08 for ``|w| <= 0.2``.
    * ``'advective'``: ``w_i (w_{i+1} - w_{i-1}) / (2h)``.
    * ``'skew'``: 2/3 conservative + 1/3 advective, which conserves the discrete energy.
    * ``'upwind'``: ``w_i (w_i - w_{i-1}) / h``, first order, upwind only where ``w >= 0``.

    The paper does not state its stencil; this is one of the documented ambiguities.

    Initial states: ``'x01' = 0.2 * 1_omega`` (0.2 B), ``'x02' = 0.2 (1 - x)^2`` and
    ``'figure' = 0.2 (1 - x^2)``.
    """
    return _burgers_problem(n, _check_diffusion(nu), coefficient, stencil=stencil, domain=domain,
                            control_region=control_region, output_weight=output_weight,
                            control_weight=control_weight, discount=discount,
                            control_bounds=control_bounds)


def _burgers_problem(n: int, nu: Any, coefficient: Any, *, stencil: str, domain: tuple,
                     control_region: tuple, output_weight: float, control_weight: float,
                     discount: float, control_bounds: tuple, parameters: tuple = ()) -> Problem:
    """:func:`burgers` with ``nu`` and ``coefficient`` numbers or CasADi symbols (declared in
    ``parameters``): the one definition behind :func:`burgers` and
    :func:`problems.parametric_burgers`."""
    mesh = Mesh1D.dirichlet(*domain, n)
    _check_states(f"burgers(n={n})", mesh, f"pass n <= {MAX_STATES:,}")
    w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
    b = mesh.indicator(*control_region)
    z = mesh.integral_weights() @ w
    rhs = nu * (mesh.second_derivative() @ w) - coefficient * _burgers_term(mesh, w, stencil) + b * u
    x = mesh.x
    return Problem(
        state=w, control=u, rhs=rhs, cost=output_weight * z**2 + control_weight * u**2,
        output=z, discount=discount, control_bounds=control_bounds, name="burgers",
        mesh=mesh,
        initial_states={"x01": 0.2 * b, "x02": 0.2 * (1 - x) ** 2, "figure": 0.2 * (1 - x**2)},
        parameters=parameters,
    )


def allen_cahn(
    n: int = 61,
    *,
    nu: float = 0.2,
    control_region: tuple[float, float] = (-0.5, 0.2),
    control_weight: float = 0.1,
    discount: float = 0.1,
    control_bounds: tuple[float, float] = (-2.0, 2.0),
) -> Problem:
    """Allen-Cahn type ``w_t = nu w_xx + w - w^3 + 1_omega u`` on (-1, 1).

    The origin is unstable for ``nu < 4 / pi^2``: the first Dirichlet mode grows at rate
    ``1 - nu pi^2 / 4`` (0.51 for ``nu = 0.2``). Cost ``int w^2 dx + control_weight u^2``,
    output the mean of ``w``. Initial state ``'bump'``: ``0.3 cos(pi x / 2)``.
    """
    nu = _check_diffusion(nu)
    mesh = Mesh1D.dirichlet(-1.0, 1.0, n)
    _check_states(f"allen_cahn(n={n})", mesh, f"pass n <= {MAX_STATES:,}")
    w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
    rhs = nu * (mesh.second_derivative() @ w) + w - w**3 + mesh.indicator(*control_region) * u
    return Problem(
        state=w, control=u, rhs=rhs,
        cost=mesh.integral_weights() @ w**2 + control_weight * u**2,
        output=mesh.average_weights(-1.0, 1.0) @ w, discount=discount,
        control_bounds=control_bounds, name="allen_cahn", mesh=mesh,
        initial_states={"bump": 0.3 * np.cos(np.pi * mesh.x / 2)},
    )


def heat_2d(
    n: int = 15,
    *,
    nu: float = 0.05,
    control_region: tuple[tuple[float, float], tuple[float, float]] = ((0.2, 0.5), (0.2, 0.5)),
    output_region: tuple[tuple[float, float], tuple[float, float]] = ((0.5, 0.8), (0.5, 0.8)),
    output_weight: float = 10.0,
    control_weight: float = 0.01,
    discount: float = 0.0,
    control_bounds: tuple[float, float] = (-5.0, 5.0),
) -> Problem:
    """2-D heat equation ``w_t = nu (w_xx + w_yy) + 1_omega u`` on the unit square.

    ``n x n`` interior nodes (state dimension ``n^2``), 5-point Laplacian, distributed control
    on the sub-square ``control_region``, output the mean over ``output_region``, cost
    ``output_weight z^2 + control_weight u^2``. Initial state ``'bump'``:
    ``sin(pi x) sin(pi y)``.
    """
    nu = _check_diffusion(nu)
    mesh = Mesh2D.dirichlet((0.0, 1.0), (0.0, 1.0), (n, n))
    _check_states(f"heat_2d(n={n}, n x n nodes)", mesh, f"pass n <= {int(MAX_STATES ** 0.5):,}")
    w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
    z = mesh.average_weights(*output_region) @ w
    rhs = nu * (mesh.laplacian() @ w) + mesh.indicator(*control_region) * u
    xy = mesh.points
    return Problem(
        state=w, control=u, rhs=rhs, cost=output_weight * z**2 + control_weight * u**2,
        output=z, discount=discount, control_bounds=control_bounds, name="heat_2d",
        mesh=mesh,
        initial_states={"bump": np.sin(np.pi * xy[:, 0]) * np.sin(np.pi * xy[:, 1])},
    )


def reaction_diffusion_2d(
    n: int = 20,
    *,
    nu: float = 0.05,
    mu: float = 0.5,
    reaction: str = "cubic",
    control_region: tuple[tuple[float, float], tuple[float, float]] = ((0.2, 0.4), (0.2, 0.4)),
    output_region: tuple[tuple[float, float], tuple[float, float]] = ((0.6, 0.8), (0.6, 0.8)),
    output_weight: float = 10.0,
    control_weight: float = 0.01,
    discount: float = 0.5,
    control_bounds: tuple[float, float] = (-5.0, 5.0),
) -> Problem:
    """2-D reaction-diffusion ``w_t = nu (w_xx + w_yy) + r(w) + 1_omega u`` on the unit square.

    The showcase for large full-order models: ``n x n`` interior nodes (state dimension
    ``n^2``; ``n = 100`` gives 10^4 states), 5-point Laplacian, homogeneous Dirichlet
    boundaries, one patch actuator on ``control_region``, output the mean over
    ``output_region``, cost ``output_weight z^2 + control_weight u^2`` (a rank-one state
    weight, so the Riccati solution has fast-decaying eigenvalues).

    ``reaction``:

    * ``'cubic'`` (default): ``r(w) = mu w - w^3`` (Schloegl / Allen-Cahn type, polynomial;
      the projection is exact and cheap).
    * ``'exp'``: ``r(w) = mu (exp(w) - 1)`` (Bratu type, not polynomial; the case for
      hyper-reduction).

    Both linearize at the origin to ``nu Laplacian + mu I``, whose largest eigenvalue is
    about ``mu - 2 nu pi^2`` (-0.49 for the defaults: stable, so balanced truncation needs
    no shift). Initial states: ``'bump'`` ``0.5 sin(pi x) sin(pi y)`` and ``'patch'``
    ``1`` on ``[0.6, 0.9]^2``.
    """
    check_choice("reaction", reaction, REACTIONS)
    nu = _check_diffusion(nu)
    mesh = Mesh2D.dirichlet((0.0, 1.0), (0.0, 1.0), (n, n))
    _check_states(f"reaction_diffusion_2d(n={n}, n x n nodes)", mesh, f"pass n <= {int(MAX_STATES ** 0.5):,}")
    w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
    r = mu * w - w**3 if reaction == "cubic" else mu * (ca.exp(w) - 1)
    rhs = nu * (mesh.laplacian() @ w) + r + mesh.indicator(*control_region) * u
    z = mesh.average_weights(*output_region) @ w
    xy = mesh.points
    return Problem(
        state=w, control=u, rhs=rhs, cost=output_weight * z**2 + control_weight * u**2,
        output=z, discount=discount, control_bounds=control_bounds,
        name=f"reaction_diffusion_2d[{reaction}]", mesh=mesh,
        initial_states={
            "bump": 0.5 * np.sin(np.pi * xy[:, 0]) * np.sin(np.pi * xy[:, 1]),
            "patch": 1.0 * mesh.indicator((0.6, 0.9), (0.6, 0.9)),
        },
    )


def allen_cahn_lshape(
    refine: int = 6,
    *,
    nu: float = 0.08,
    element: str = "P1",
    output_weight: float = 10.0,
    control_weight: float = 0.01,
    discount: float = 0.1,
    control_bounds: tuple[float, float] = (-5.0, 5.0),
) -> Problem:
    """Allen-Cahn ``w_t = nu Lap w + w - w^3`` on the L-shaped room, finite elements.

    The L-shape ``(-1, 1)^2`` minus the quadrant ``(0, 1)^2``, homogeneous Dirichlet walls,
    P1 (or P2) elements on scikit-fem's mesh refined ``refine`` times (n = 12033 free nodes
    for ``refine=6``, 705 for 4, 161 for 3; :class:`problems.fem.FESpace`), the reaction by
    group finite elements (``M N(w)``). The origin is unstable: the first Dirichlet
    eigenvalue of the L-shape is about 9.64, so for ``nu = 0.08`` the first mode grows at
    about ``1 - 0.08 * 9.64 = 0.23`` (the second, 15.2, decays). One control on the patch
    ``(-0.8, -0.4)^2`` (lower-left arm), output the mean over ``(-0.8, -0.4) x (0.4, 0.8)``
    (upper-left arm); cost ``output_weight z^2 + control_weight u^2``, discount 0.1 (as
    :func:`allen_cahn`). Initial states:
    ``'bump'`` (a positive bump over the room) and ``'wave'`` (a sign-changing one).
    """
    from .fem import FESpace, fem_problem

    space = FESpace("lshape", refine, element=element, boundary="dirichlet")
    return fem_problem(
        space, nu=nu, reaction=lambda w: w - w**3,
        control_regions=(((-0.8, -0.4), (-0.8, -0.4)),),
        output_region=((-0.8, -0.4), (0.4, 0.8)), weights=(output_weight, control_weight),
        discount=discount, control_bounds=control_bounds,
        initial_states={
            "bump": lambda x, y: 0.5 * (1 - x**2) * (1 - y**2),
            "wave": lambda x, y: 0.5 * np.sin(np.pi * x) * (1 - y**2),
        },
        name="allen_cahn_lshape",
    )
