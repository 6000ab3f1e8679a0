"""Finite elements on triangles (scikit-fem): ``M y' = -nu K y + advection + M N(y) + B u``.

:class:`FESpace` is a Lagrange space (P1 or P2) on a mesh from one of scikit-fem's generators
(``'square'`` the unit square, ``'lshape'`` the L-shaped ``(-1, 1)^2`` minus a quadrant,
``'disc'`` the unit disc), refined ``refine`` times, with homogeneous Dirichlet (the boundary
degrees of freedom removed) or natural Neumann boundaries. The state is the vector of the
free degrees of freedom (nodal values: the Lagrange basis is nodal, for P2 the edge
midpoints too). It assembles the matrices of a problem:

* :meth:`FESpace.stiffness` ``K_ij = int grad phi_j . grad phi_i``, :meth:`FESpace.mass`
  ``M_ij = int phi_j phi_i`` (or the lumped, diagonal M), :meth:`FESpace.advection`
  ``int (b . grad phi_j) phi_i``;
* :meth:`FESpace.indicator`: the control operator of a subdomain, ``B_i = int_Omega_c phi_i``;
* :meth:`FESpace.mean`: the output row of a subdomain mean, ``z = c'y = |Omega_o|^-1 int_Omega_o y``;
* :meth:`FESpace.group_nonlinearity`: ``M N(y)`` with ``N`` applied to the nodal values
  (group finite elements: the nonlinearity interpolated in the same space), a CasADi
  expression whose AD linearization is ``M N'(y*)``, with DEIM-friendly entries (one
  nodal value per entry of ``N``).

:func:`fem_problem` builds a :class:`problems.Problem` with ``mass=M`` from these pieces.
scikit-fem (BSD-3, NumPy and SciPy only) is imported on first use of a space.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp

from .container import check_choice, whole_number
from .problem import Problem

__all__ = ["FESpace", "fem_problem", "DOMAINS", "ELEMENTS", "FE_BOUNDARIES", "SYMBOLS"]

#: Meshes from scikit-fem's generators.
DOMAINS = {
    "square": "the unit square (0, 1)^2 (MeshTri.init_sqsymmetric)",
    "lshape": "the L-shaped (-1, 1)^2 minus a quadrant (MeshTri.init_lshaped)",
    "disc": "the unit disc (MeshTri.init_circle)",
}
#: Lagrange elements on triangles.
ELEMENTS = {"P1": "piecewise linear", "P2": "piecewise quadratic"}
#: Boundary conditions on the whole boundary.
FE_BOUNDARIES = {
    "dirichlet": "homogeneous Dirichlet: the boundary degrees of freedom are removed",
    "neumann": "homogeneous Neumann (natural): all degrees of freedom are states",
}

#: CasADi symbol types of :func:`fem_problem`.
SYMBOLS = {"MX": "sparse matrix nodes (fast to build)", "SX": "scalar expressions"}

Region = Any  # ((x0, x1), (y0, y1)) box or a callable (x, y) -> bool array


def _to_dm(matrix: Any) -> ca.DM:
    m = sp.csc_matrix(matrix)
    m.eliminate_zeros()
    m.sort_indices()
    return ca.DM(m)


def _region_function(name: str, region: Region) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    if callable(region):
        return lambda x, y: np.asarray(region(x, y), dtype=float)
    try:
        (x0, x1), (y0, y1) = ((float(a), float(b)) for a, b in region)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a box ((x0, x1), (y0, y1)) or a callable (x, y) -> bool, "
                        f"got {region!r}") from None
    if not (x0 < x1 and y0 < y1):
        raise ValueError(f"{name}={region!r} is an empty box; pass x0 < x1 and y0 < y1")
    return lambda x, y: ((x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)).astype(float)


@dataclass(frozen=True, eq=False)
class FESpace:
    """A Lagrange finite-element space on a generated triangle mesh.

    Parameters
    ----------
    domain : {'square', 'lshape', 'disc'}
        See :data:`DOMAINS`.
    refine : int
        Uniform refinements of the generator's mesh (each halves the mesh size h).
    element : {'P1', 'P2'}
    boundary : {'dirichlet', 'neumann'}

    Attributes
    ----------
    n : int
        Number of free degrees of freedom (the state dimension).
    h : float
        Largest edge length.
    """

    domain: str = "square"
    refine: int = 4
    element: str = "P1"
    boundary: str = "dirichlet"
    n: int = field(init=False)

    def __post_init__(self) -> None:
        check_choice("domain", self.domain, DOMAINS)
        check_choice("element", self.element, ELEMENTS)
        check_choice("boundary", self.boundary, FE_BOUNDARIES)
        object.__setattr__(self, "refine", whole_number("refine", self.refine, least=0))
        if self.refine > 9:
            raise ValueError(f"refine={self.refine} gives more than 10^6 triangles; pass refine <= 9")
        object.__setattr__(self, "n", int(self.free.size))
        if self.n < 2:
            raise ValueError(f"FESpace({self.domain!r}, refine={self.refine}, boundary={self.boundary!r}) "
                             f"has {self.n} free degrees of freedom; pass a larger refine")

    # -- scikit-fem objects ---------------------------------------------------------------
    @cached_property
    def mesh(self) -> Any:
        """The ``skfem.MeshTri``."""
        import skfem

        if self.domain == "disc":  # refined with the new boundary nodes on the circle
            return skfem.MeshTri.init_circle(self.refine)
        init = {"square": skfem.MeshTri.init_sqsymmetric, "lshape": skfem.MeshTri.init_lshaped}
        return init[self.domain]().refined(self.refine)

    @cached_property
    def basis(self) -> Any:
        """The ``skfem.Basis`` of all degrees of freedom."""
        import skfem

        element = skfem.ElementTriP1() if self.element == "P1" else skfem.ElementTriP2()
        return skfem.Basis(self.mesh, element)

    @cached_property
    def free(self) -> np.ndarray:
        """Indices of the free degrees of freedom among all of them, shape (n,)."""
        if self.boundary == "neumann":
            return np.arange(self.basis.N)
        return np.asarray(self.basis.complement_dofs(self.basis.get_dofs()), dtype=int)

    @property
    def nodes(self) -> np.ndarray:
        """Coordinates of the free degrees of freedom, shape (n, 2)."""
        return np.ascontiguousarray(self.basis.doflocs[:, self.free].T)

    @property
    def h(self) -> float:
        p, t = self.mesh.p, self.mesh.t
        edges = [np.linalg.norm(p[:, t[i]] - p[:, t[(i + 1) % 3]], axis=0) for i in range(3)]
        return float(np.max(edges))

    def _restrict(self, A: Any) -> sp.csc_array:
        f = self.free
        return sp.csc_array(sp.csr_array(A)[f][:, f])

    # -- matrices -------------------------------------------------------------------------
    @cached_property
    def _stiffness(self) -> sp.csc_array:
        from skfem import BilinearForm
        from skfem.helpers import dot, grad

        form = BilinearForm(lambda u, v, w: dot(grad(u), grad(v)))
        return self._restrict(form.assemble(self.basis))

    def stiffness(self) -> sp.csc_array:
        """``K_ij = int grad phi_j . grad phi_i``, shape (n, n), symmetric positive
        (semi)definite."""
        return self._stiffness.copy()

    @cached_property
    def _mass(self) -> sp.csc_array:
        from skfem import BilinearForm

        form = BilinearForm(lambda u, v, w: u * v)
        return self._restrict(form.assemble(self.basis))

    def mass(self, *, lumped: bool = False) -> sp.csc_array:
        """``M_ij = int phi_j phi_i``, shape (n, n), SPD; ``lumped=True``: its row sums on
        the diagonal (for P1; for P2 the row sums are not all positive and are refused)."""
        if not lumped:
            return self._mass.copy()
        d = np.asarray(self._mass.sum(axis=1)).reshape(-1)
        if np.any(d <= 0):
            raise ValueError(f"the lumped {self.element} mass has non-positive row sums; lump "
                             "only P1 masses (pass lumped=False)")
        return sp.csc_array(sp.diags(d))

    def advection(self, velocity: tuple[float, float]) -> sp.csc_array:
        """``int (b . grad phi_j) phi_i`` for a constant velocity ``b``, shape (n, n)."""
        from skfem import BilinearForm

        try:
            bx, by = (float(v) for v in velocity)
        except (TypeError, ValueError):
            raise ValueError(f"velocity={velocity!r} must be two numbers (bx, by)") from None
        if not (np.isfinite(bx) and np.isfinite(by)):
            raise ValueError(f"velocity={velocity!r} must be finite")
        form = BilinearForm(lambda u, v, w: (bx * u.grad[0] + by * u.grad[1]) * v)
        return self._restrict(form.assemble(self.basis))

    def indicator(self, region: Region) -> np.ndarray:
        """``int_region phi_i``: the control operator of the region's indicator, shape (n,).

        ``region``: a box ``((x0, x1), (y0, y1))`` or a callable ``(x, y) -> bool``, evaluated
        at the quadrature points (the region's edge is resolved to the mesh size).
        """
        from skfem import LinearForm

        chi = _region_function("region", region)
        form = LinearForm(lambda v, w: chi(w.x[0], w.x[1]) * v)
        b = np.asarray(form.assemble(self.basis))[self.free]
        if not np.any(b):
            raise ValueError(f"region={region!r} holds no quadrature point of the mesh; pass a "
                             "larger region or refine the mesh")
        return b

    def mean(self, region: Region) -> np.ndarray:
        """Row ``c`` of the output ``z = c'y``, the mean of ``y`` over the region, shape (n,)."""
        from skfem import Functional

        chi = _region_function("region", region)
        area = Functional(lambda w: chi(w.x[0], w.x[1])).assemble(self.basis)
        return self.indicator(region) / float(area)

    def interpolate(self, function: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> np.ndarray:
        """Nodal values ``function(x, y)`` at the free degrees of freedom, shape (n,)."""
        x, y = self.nodes.T
        values = np.asarray(function(x, y), dtype=float)
        if values.size != self.n:
            raise ValueError(f"function(x, y) returned {values.size} values (shape {values.shape}) at "
                             f"the {self.n} free nodes; return one value per node (x, y of shape "
                             f"({self.n},))")
        return values.reshape(self.n)

    def group_nonlinearity(self, state: Any, nonlinearity: Callable[[Any], Any]) -> Any:
        """``M N(y)``: the nonlinearity applied to the nodal values, tested with the mass.

        Parameters
        ----------
        state : casadi.SX, shape (n, 1)
        nonlinearity : callable
            Elementwise CasADi function, e.g. ``lambda w: w - w**3``.

        Returns
        -------
        casadi.SX, shape (n, 1)
        """
        if not callable(nonlinearity):
            raise TypeError(f"the nonlinearity (reaction) must be a callable w -> N(w), got "
                            f"{type(nonlinearity).__name__} {nonlinearity!r}; e.g. lambda w: w - w**3")
        value = nonlinearity(state)
        if not hasattr(value, "shape") or tuple(value.shape) != tuple(state.shape):
            raise ValueError(f"the nonlinearity (reaction) must act elementwise, returning the "
                             f"state's shape {tuple(state.shape)}, got "
                             f"{tuple(getattr(value, 'shape', ())) or type(value).__name__}")
        return ca.mtimes(_to_dm(self._mass), value)

    def dirichlet_eigenvalues(self, k: int = 6) -> np.ndarray:
        """The ``k`` smallest eigenvalues of ``K x = mu M x`` (the Laplacian's), increasing."""
        import scipy.sparse.linalg as spla

        k = whole_number("k", k)
        mu = spla.eigsh(self._stiffness, k=k, M=self._mass, sigma=0.0, which="LM",
                        return_eigenvectors=False)
        return np.sort(mu)


def fem_problem(
    space: FESpace,
    *,
    nu: float,
    reaction: Callable[[Any], Any] | None = None,
    velocity: tuple[float, float] | None = None,
    control_regions: tuple[Region, ...],
    output_region: Region | None = None,
    weights: tuple[float, float] = (10.0, 0.01),
    discount: float = 0.0,
    control_bounds: tuple[float, float] | None = None,
    initial_states: Mapping[str, Any] | None = None,
    symbols: str = "MX",
    name: str = "fem",
) -> Problem:
    """The problem ``M y' = -nu K y - A_b y + M N(y) + sum_j B_j u_j`` on a finite-element space.

    Parameters
    ----------
    space : FESpace
    nu : float
        Diffusion, ``> 0``.
    reaction : callable, optional
        Elementwise CasADi nonlinearity ``N`` (group finite elements,
        :meth:`FESpace.group_nonlinearity`), e.g. ``lambda w: w - w**3`` for Allen-Cahn.
    velocity : (bx, by), optional
        Constant advection velocity.
    control_regions : tuple of regions
        One control per region (its indicator, :meth:`FESpace.indicator`).
    output_region : region, optional
        The output is the mean over it; the cost is then
        ``output_weight z^2 + control_weight |u|^2`` (a state weight of rank one, as the
        low-rank Riccati solver needs), else ``int y^2 + control_weight |u|^2``.
    weights : (output_weight, control_weight)
        Default ``(10, 0.01)``.
    discount : float
    control_bounds : (lo, hi), optional
    initial_states : mapping of str to callable or array, optional
        Named initial states: a function ``(x, y) -> values`` (interpolated at the nodes,
        :meth:`FESpace.interpolate`) or nodal values of shape (n,).
    symbols : {'MX', 'SX'}
        CasADi symbols of the expressions. ``'MX'`` (default) keeps the sparse matrices as
        single matrix-vector nodes, so building and differentiating cost O(nnz) (at n = 10^4
        about 4x faster than ``'SX'``, whose scalar graph has a node per nonzero);
        :func:`reduction.project` expands them to SX where it needs scalar expressions.
    name : str

    Returns
    -------
    Problem
        With ``mass`` the space's mass matrix and ``mesh`` the space.
    """
    if not isinstance(space, FESpace):
        raise TypeError(f"space must be a problems.fem.FESpace, got {type(space).__name__} {space!r}; "
                        "e.g. FESpace('lshape', 5)")
    if not (isinstance(nu, (int, float)) and np.isfinite(nu) and nu > 0):
        raise ValueError(f"nu={nu!r} must be a positive number")
    if not control_regions:
        raise ValueError("control_regions is empty; pass at least one region to control")
    kind = {"MX": ca.MX, "SX": ca.SX}[check_choice("symbols", symbols, SYMBOLS)]
    try:
        output_weight, control_weight = (float(v) for v in weights)
    except (TypeError, ValueError):
        raise ValueError(f"weights={weights!r} must be two numbers (output_weight, control_weight)") from None
    if not (np.isfinite(output_weight) and output_weight >= 0):
        raise ValueError(f"weights={weights!r}: the output weight must be finite and >= 0 (the cost "
                         "must be bounded below)")
    if not (np.isfinite(control_weight) and control_weight > 0):
        raise ValueError(f"weights={weights!r}: the control weight must be finite and > 0 (R positive "
                         "definite, as the Riccati basis and the LQR reference need)")
    n = space.n
    w = kind.sym("w", n)
    u = kind.sym("u", len(control_regions))
    rhs = -float(nu) * ca.mtimes(_to_dm(space._stiffness), w)
    if velocity is not None:
        rhs = rhs - ca.mtimes(_to_dm(space.advection(velocity)), w)
    if reaction is not None:
        rhs = rhs + space.group_nonlinearity(w, reaction)
    B = np.column_stack([space.indicator(r) for r in control_regions])
    rhs = rhs + ca.DM(B) @ u
    output = None
    if output_region is not None:
        output = ca.DM(space.mean(output_region)[None, :]) @ w
        cost = output_weight * ca.sumsqr(output) + control_weight * ca.sumsqr(u)
    else:
        cost = ca.dot(w, ca.mtimes(_to_dm(space._mass), w)) + control_weight * ca.sumsqr(u)
    states = {k: space.interpolate(v) if callable(v) else v
              for k, v in (initial_states or {}).items()}
    return Problem(state=w, control=u, rhs=rhs, cost=cost, output=output, discount=discount,
                   control_bounds=control_bounds, name=name, mesh=space, mass=space.mass(),
                   initial_states=states)
