"""Finite elements on triangles and tetrahedra (scikit-fem): ``M y' = -nu K y + advection + M N(y) + B u``.

:class:`FESpace` is a Lagrange space (P1 or P2) on a mesh from one of scikit-fem's generators
(``'square'`` the unit square, ``'lshape'`` the L-shaped ``(-1, 1)^2`` minus a quadrant,
``'disc'`` the unit disc, ``'cube'`` the unit cube in tetrahedra) or from a file
(:meth:`FESpace.from_file`, meshio), refined ``refine`` times, with homogeneous Dirichlet
(the boundary degrees of freedom removed), natural Neumann or Robin (``du/dn + alpha u = 0``,
``alpha int_Gamma u v ds`` added to the stiffness) boundaries, on the whole boundary or on
named parts of it (:class:`BoundaryPart`, the rest gets ``boundary``). The state is the vector of the
free degrees of freedom (nodal values: the Lagrange basis is nodal, for P2 the edge
midpoints too). It assembles the matrices of a problem:

* :meth:`FESpace.stiffness` ``K_ij = int grad phi_j . grad phi_i``, :meth:`FESpace.mass`
  ``M_ij = int phi_j phi_i`` (or the lumped, diagonal M), :meth:`FESpace.advection`
  ``int (b . grad phi_j) phi_i``;
* :meth:`FESpace.indicator`: the control operator of a subdomain, ``B_i = int_Omega_c phi_i``;
* :meth:`FESpace.boundary_control`: the control operator of a named boundary part
  (:class:`BoundaryPart`), ``B_i = int_Gamma_c phi_i ds`` (the flux ``nu du/dn = u`` there);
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
from .problem import ElementMass, Problem

__all__ = ["FESpace", "BoundaryPart", "fem_problem", "DOMAINS", "ELEMENTS", "FE_BOUNDARIES", "SYMBOLS"]

#: Meshes from scikit-fem's generators.
DOMAINS = {
    "square": "the unit square (0, 1)^2 (MeshTri.init_sqsymmetric)",
    "lshape": "the L-shaped (-1, 1)^2 minus a quadrant (MeshTri.init_lshaped)",
    "disc": "the unit disc (MeshTri.init_circle)",
    "cube": "the unit cube (0, 1)^3 in tetrahedra (MeshTet, 5 per cube), 3-D",
    "file": "a triangle or tetrahedron mesh read from a file by meshio (FESpace.from_file)",
}
#: Lagrange elements on triangles (and tetrahedra).
ELEMENTS = {"P1": "piecewise linear", "P2": "piecewise quadratic"}
#: Boundary conditions on the whole boundary (or on the rest of it and on each BoundaryPart).
FE_BOUNDARIES = {
    "dirichlet": "homogeneous Dirichlet: the boundary degrees of freedom are removed",
    "neumann": "homogeneous Neumann (natural): all degrees of freedom are states",
    "robin": "Robin du/dn + alpha u = 0 (alpha > 0): alpha int u v ds added to the stiffness",
}
_MAX_REFINE = {"cube": 6, "file": 6}  # 3-D: each refinement multiplies the cells by 8

#: CasADi symbol types of :func:`fem_problem`.
SYMBOLS = {"MX": "sparse matrix nodes (fast to build)", "SX": "scalar expressions"}

Region = Any  # ((x0, x1), (y0, y1)) box or a callable (x, y) -> bool array


def _to_dm(matrix: Any) -> ca.DM:
    m = sp.csc_matrix(matrix)
    m.eliminate_zeros()
    m.sort_indices()
    return ca.DM(m)


_AXES = ("x", "y", "z")


def _box_text(dim: int) -> str:
    return "(" + ", ".join(f"({a}0, {a}1)" for a in _AXES[:dim]) + ")"


def _box(name: str, region: Any, dim: int | None, *, flat: bool) -> tuple[tuple[float, float], ...]:
    """``region`` as ``dim`` float pairs (any number for ``dim=None``, before a mesh is known);
    ``flat``: a pair may be one value (a side ``x = 0``)."""
    try:
        box = tuple((float(a), float(b)) for a, b in region)
    except (TypeError, ValueError):
        box = None
    if dim is None and box is None:
        raise TypeError(f"{name} must be a box ((x0, x1), (y0, y1)) (three pairs in 3-D) or a callable "
                        f"(x, y[, z]) -> bool, got {region!r}") from None
    if dim is not None and (box is None or len(box) != dim):
        what = "(x, y)" if dim == 2 else "(x, y, z)"
        raise TypeError(f"{name} must be a box {_box_text(dim)} or a callable {what} -> bool for this "
                        f"{dim}-D mesh, got {region!r}") from None
    if not all(np.isfinite(box).ravel()) or any((a > b) if flat else (a >= b) for a, b in box):
        fix = "lo <= hi (lo == hi for a side, e.g. x = 0)" if flat else "lo < hi"
        raise ValueError(f"{name}={region!r} is an empty box; pass finite bounds with {fix} on each axis")
    return box


def _region_nd(name: str, region: Region, dim: int, *, flat: bool = False,
               scale: float = 1.0) -> Callable[..., np.ndarray]:
    """The region as a function of the coordinates ``(x, y[, z])`` (arrays) -> 0/1 floats.

    ``flat`` (boundary parts): boxes may be flat and are widened by ``1e-9 scale``."""
    if callable(region):
        return lambda *x: np.asarray(region(*x), dtype=float)
    box = _box(name, region, dim, flat=flat)
    tol = 1e-9 * scale if flat else 0.0

    def chi(*x: np.ndarray) -> np.ndarray:
        inside = np.ones(np.shape(x[0]), dtype=bool)
        for xi, (lo, hi) in zip(x, box):
            inside &= (xi >= lo - tol) & (xi <= hi + tol)
        return inside.astype(float)

    return chi


@dataclass(frozen=True)
class BoundaryPart:
    """A named part of the boundary: the boundary facets whose midpoints lie in ``region``.

    Parameters
    ----------
    name : str
        Names the part for :meth:`FESpace.boundary_control` and ``fem_problem``'s
        ``control_regions``.
    region : box or callable
        A box ``((x0, x1), (y0, y1))`` (in 3-D three pairs; a pair may be flat, ``(0, 0)``
        for the side ``x = 0``) or a callable ``(x, y) -> bool`` (``(x, y, z)`` in 3-D) of
        the facet midpoints, shape (k,) each.
    condition : {'neumann', 'dirichlet', 'robin'}
        Its boundary condition (default ``'neumann'``), see :data:`FE_BOUNDARIES`.
    alpha : float, optional
        The Robin coefficient, ``> 0``; only (and required) with ``condition='robin'``.

    Examples
    --------
    >>> left = BoundaryPart("left", ((0, 0), (0, 1)))  # the side x = 0 of the unit square
    """

    name: str
    region: Region
    condition: str = "neumann"
    alpha: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise TypeError(f"BoundaryPart name must be a non-empty str, got {self.name!r}")
        check_choice("condition", self.condition, FE_BOUNDARIES)
        if not callable(self.region):
            object.__setattr__(self, "region", _box(f"BoundaryPart {self.name!r}: region", self.region,
                                                    None, flat=True))
        object.__setattr__(self, "alpha", _robin_alpha(f"BoundaryPart {self.name!r}", self.condition,
                                                       self.alpha, "condition"))


def _robin_alpha(owner: str, condition: str, alpha: Any, key: str) -> float | None:
    """``alpha`` checked against the condition: a positive float for Robin, else None."""
    if condition != "robin":
        if alpha is not None:
            raise ValueError(f"{owner}: alpha={alpha!r} is the Robin coefficient but {key}="
                             f"{condition!r}; pass {key}='robin' or drop alpha")
        return None
    if alpha is None:
        raise ValueError(f"{owner}: {key}='robin' needs the Robin coefficient alpha > 0 "
                         "(du/dn + alpha u = 0), e.g. alpha=1.0")
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float, np.integer, np.floating)) \
            or not (np.isfinite(alpha) and alpha > 0):
        raise ValueError(f"{owner}: alpha={alpha!r} must be a positive finite number (du/dn + alpha u = 0; "
                         "alpha = 0 is boundary 'neumann')")
    return float(alpha)


@dataclass(frozen=True, eq=False)
class FESpace:
    """A Lagrange finite-element space on a generated (or read) triangle or tetrahedron mesh.

    Parameters
    ----------
    domain : {'square', 'lshape', 'disc', 'cube', 'file'}
        See :data:`DOMAINS`; ``'file'`` is made by :meth:`from_file`.
    refine : int
        Uniform refinements of the generator's mesh (each halves the mesh size h).
    element : {'P1', 'P2'}
    boundary : {'dirichlet', 'neumann', 'robin'}
        The condition on the boundary outside ``parts`` (all of it without parts).
    alpha : float, optional
        The Robin coefficient of ``boundary='robin'`` (``du/dn + alpha u = 0``), ``> 0``.
    parts : tuple of BoundaryPart
        Named boundary parts with their own conditions; a facet belongs to the first part
        whose region holds its midpoint.
    file : str, optional
        The mesh file of ``domain='file'``.
    cells : int, optional
        ``'cube'`` only: a tensor mesh of ``cells^3`` cubes of 6 tetrahedra each
        (``MeshTet.init_tensor``, h = sqrt(3)/cells) instead of the 5-tetrahedron cube refined
        ``refine`` times; the Dirichlet cube has ``(cells - 1)^3`` P1 unknowns.

    Attributes
    ----------
    n : int
        Number of free degrees of freedom (the state dimension).
    dim : int
        2 (triangles) or 3 (tetrahedra).
    h : float
        Largest edge length.

    Examples
    --------
    >>> space = FESpace("square", 3, boundary="dirichlet",
    ...                 parts=(BoundaryPart("left", ((0, 0), (0, 1))),))  # Neumann at x = 0
    >>> b = space.boundary_control("left")  # the flux control nu du/dn = u there
    """

    domain: str = "square"
    refine: int = 4
    element: str = "P1"
    boundary: str = "dirichlet"
    alpha: float | None = None
    parts: tuple[BoundaryPart, ...] = ()
    file: str | None = None
    cells: int | None = None
    n: int = field(init=False)

    def __post_init__(self) -> None:
        check_choice("domain", self.domain, DOMAINS)
        check_choice("element", self.element, ELEMENTS)
        check_choice("boundary", self.boundary, FE_BOUNDARIES)
        object.__setattr__(self, "refine", whole_number("refine", self.refine, least=0))
        most = _MAX_REFINE.get(self.domain, 9)
        if self.refine > most:
            raise ValueError(f"refine={self.refine} on {self.domain!r} gives more than 10^6 cells; "
                             f"pass refine <= {most}")
        object.__setattr__(self, "alpha", _robin_alpha("FESpace", self.boundary, self.alpha, "boundary"))
        if (self.domain == "file") != (self.file is not None):
            raise ValueError(f"domain={self.domain!r} with file={self.file!r}: a mesh file goes with "
                             "domain='file'; use FESpace.from_file(path, ...)")
        if isinstance(self.parts, BoundaryPart) or not isinstance(self.parts, (tuple, list)) \
                or not all(isinstance(q, BoundaryPart) for q in self.parts):
            raise TypeError(f"parts must be a tuple of problems.fem.BoundaryPart, got {self.parts!r}; "
                            "e.g. parts=(BoundaryPart('left', ((0, 0), (0, 1))),)")
        object.__setattr__(self, "parts", tuple(self.parts))
        if self.cells is not None:
            object.__setattr__(self, "cells", whole_number("cells", self.cells, least=1))
            if self.domain != "cube" or self.refine != 0:
                raise ValueError(f"cells={self.cells} makes a tensor mesh of the 'cube' (with refine=0), "
                                 f"got domain={self.domain!r}, refine={self.refine}; drop cells or pass "
                                 "FESpace('cube', 0, cells=...)")
            if self.cells > 100:
                raise ValueError(f"cells={self.cells} gives more than 6 10^6 tetrahedra; pass cells <= 100")
        names = [q.name for q in self.parts]
        if len(set(names)) != len(names):
            raise ValueError(f"parts names a boundary part twice: {names}; give each part its own name")
        object.__setattr__(self, "n", int(self.free.size))
        if self.n < 2:
            raise ValueError(f"FESpace({self.domain!r}, refine={self.refine}, boundary={self.boundary!r}) "
                             f"has {self.n} free degrees of freedom; pass a larger refine")

    @classmethod
    def from_file(cls, path: str | Any, *, refine: int = 0, element: str = "P1",
                  boundary: str = "dirichlet", alpha: float | None = None,
                  parts: tuple[BoundaryPart, ...] = ()) -> FESpace:
        """The space on a triangle or tetrahedron mesh read from ``path`` (gmsh ``.msh`` or any
        format meshio reads, by scikit-fem's ``Mesh.load``; meshio must be installed).

        The other parameters are those of :class:`FESpace`. The file is read again when the
        space is loaded from a saved problem, so it must stay where it is.
        """
        import os

        if not isinstance(path, (str, os.PathLike)):
            raise TypeError(f"path must be the mesh file's path (a str or os.PathLike), got "
                            f"{type(path).__name__} {path!r}")
        return cls("file", refine, element, boundary, alpha, tuple(parts), os.fspath(path), None)

    # -- scikit-fem objects ---------------------------------------------------------------
    @cached_property
    def mesh(self) -> Any:
        """The ``skfem.MeshTri`` (``skfem.MeshTet`` in 3-D)."""
        import skfem

        if self.domain == "file":
            return _load_mesh(self.file).refined(self.refine)
        if self.cells is not None:
            x = np.linspace(0.0, 1.0, self.cells + 1)
            return skfem.MeshTet.init_tensor(x, x, x)
        if self.domain == "disc":  # refined with the new boundary nodes on the circle
            return skfem.MeshTri.init_circle(self.refine)
        init = {"square": skfem.MeshTri.init_sqsymmetric, "lshape": skfem.MeshTri.init_lshaped,
                "cube": skfem.MeshTet}
        return init[self.domain]().refined(self.refine)

    @property
    def dim(self) -> int:
        """2 (triangles) or 3 (tetrahedra)."""
        return int(self.mesh.p.shape[0])

    @cached_property
    def _element(self) -> Any:
        import skfem

        kinds = {(2, "P1"): skfem.ElementTriP1, (2, "P2"): skfem.ElementTriP2,
                 (3, "P1"): skfem.ElementTetP1, (3, "P2"): skfem.ElementTetP2}
        return kinds[self.dim, self.element]()

    @cached_property
    def basis(self) -> Any:
        """The ``skfem.Basis`` of all degrees of freedom."""
        import skfem

        return skfem.Basis(self.mesh, self._element)

    @cached_property
    def _facets(self) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """The boundary facets of each part (by name) and those of the rest."""
        mesh = self.mesh
        facets = np.asarray(mesh.boundary_facets(), dtype=int)
        mid = mesh.p[:, mesh.facets[:, facets]].mean(axis=1)  # (dim, k)
        scale = float(np.ptp(mesh.p, axis=1).max())
        unclaimed = np.ones(facets.size, dtype=bool)
        out = {}
        for i, part in enumerate(self.parts):
            chi = _region_nd(f"parts[{i}] ({part.name!r}) region", part.region, self.dim, flat=True,
                             scale=scale)
            hit = np.asarray(chi(*mid))
            if hit.shape != (facets.size,):
                raise ValueError(f"parts[{i}] ({part.name!r}): the region returned shape {hit.shape} "
                                 f"for {facets.size} facet midpoints; return one bool per point")
            take = unclaimed & (hit > 0)
            if not take.any():
                raise ValueError(f"parts[{i}] ({part.name!r}): region={part.region!r} holds no boundary "
                                 f"facet midpoint left by the parts before it; pass a region that "
                                 f"touches the boundary (e.g. ((0, 0), (0, 1)) for the side x = 0)")
            out[part.name] = facets[take]
            unclaimed &= ~take
        return out, facets[unclaimed]

    def _conditions(self) -> list[tuple[str, float | None, np.ndarray]]:
        named, rest = self._facets
        groups = [(q.condition, q.alpha, named[q.name]) for q in self.parts]
        return groups + ([(self.boundary, self.alpha, rest)] if rest.size else [])

    @cached_property
    def free(self) -> np.ndarray:
        """Indices of the free degrees of freedom among all of them, shape (n,)."""
        if not self.parts:  # the whole boundary
            if self.boundary != "dirichlet":
                return np.arange(self.basis.N)
            return np.asarray(self.basis.complement_dofs(self.basis.get_dofs()), dtype=int)
        fixed = [f for c, _, f in self._conditions() if c == "dirichlet"]
        if not fixed:
            return np.arange(self.basis.N)
        dofs = self.basis.get_dofs(facets=np.concatenate(fixed))
        return np.asarray(self.basis.complement_dofs(dofs), dtype=int)

    @property
    def nodes(self) -> np.ndarray:
        """Coordinates of the free degrees of freedom, shape (n, dim)."""
        return np.ascontiguousarray(self.basis.doflocs[:, self.free].T)

    @property
    def h(self) -> float:
        p, t = self.mesh.p, self.mesh.t
        k = t.shape[0]
        edges = [np.linalg.norm(p[:, t[i]] - p[:, t[j]], axis=0) for i in range(k) for j in range(i)]
        return float(np.max(edges))

    def _facet_basis(self, facets: np.ndarray) -> Any:
        import skfem

        return skfem.FacetBasis(self.mesh, self._element, facets=facets)

    def _restrict(self, A: Any) -> sp.csc_array:
        f = self.free
        return sp.csc_array(sp.csr_array(A)[f][:, f])

    # -- matrices -------------------------------------------------------------------------
    @cached_property
    def _stiffness(self) -> sp.csc_array:
        from skfem import BilinearForm
        from skfem.helpers import dot, grad

        form = BilinearForm(lambda u, v, w: dot(grad(u), grad(v)))
        K = form.assemble(self.basis)
        robin = [(a, f) for c, a, f in self._conditions() if c == "robin"]
        if robin:
            edge = BilinearForm(lambda u, v, w: u * v)
            K = K + sum(a * edge.assemble(self._facet_basis(f)) for a, f in robin)
        return self._restrict(K)

    def stiffness(self) -> sp.csc_array:
        """``K_ij = int grad phi_j . grad phi_i`` (plus ``alpha int_Gamma_R phi_j phi_i ds`` on
        the Robin boundary), shape (n, n), symmetric positive (semi)definite."""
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

    def mass_elements(self) -> ElementMass:
        """The mass matrix as its element sum ``M = sum_e |det J_e| P_e' M_ref P_e``.

        ``M_ref`` is the reference simplex's mass matrix of the element (assembled by
        scikit-fem on the one-element reference mesh, exact quadrature), ``|det J_e|`` the
        affine map's Jacobian, ``P_e`` the element's free unknowns (``-1`` for removed
        Dirichlet nodes). :func:`problems.problem.check_mass` proves M positive definite
        from it without factorizing M (and checks that M equals this sum).

        Returns
        -------
        problems.problem.ElementMass
            ``dofs`` shape (E, k), ``weights`` shape (E,), ``reference`` shape (k, k).
        """
        import skfem
        from skfem import BilinearForm

        ref_mesh = type(self.mesh).init_refdom()
        ref_basis = skfem.Basis(ref_mesh, self._element)
        local = ref_basis.element_dofs[:, 0]
        R = BilinearForm(lambda u, v, w: u * v).assemble(ref_basis).toarray()[np.ix_(local, local)]
        index = np.full(self.basis.N, -1, dtype=np.int64)
        index[self.free] = np.arange(self.n)
        weights = np.abs(np.asarray(self.basis.mapping.detA, dtype=float)) / float(ref_basis.mapping.detA[0])
        return ElementMass(dofs=index[self.basis.element_dofs.T], weights=weights, reference=R, n=self.n)

    def advection(self, velocity: tuple[float, ...]) -> sp.csc_array:
        """``int (b . grad phi_j) phi_i`` for a constant velocity ``b`` (``dim`` numbers), shape
        (n, n)."""
        from skfem import BilinearForm

        names = ("bx", "by", "bz")[:self.dim]
        try:
            b = tuple(float(v) for v in velocity)
        except (TypeError, ValueError):
            b = ()
        if len(b) != self.dim:
            raise ValueError(f"velocity={velocity!r} must be {('two', 'three')[self.dim - 2]} numbers "
                             f"({', '.join(names)})") from None
        if not all(np.isfinite(b)):
            raise ValueError(f"velocity={velocity!r} must be finite")
        form = BilinearForm(lambda u, v, w: sum(bi * gi for bi, gi in zip(b, u.grad)) * v)
        return self._restrict(form.assemble(self.basis))

    def indicator(self, region: Region) -> np.ndarray:
        """``int_region phi_i``: the control operator of the region's indicator, shape (n,).

        ``region``: a box ``((x0, x1), (y0, y1))`` or a callable ``(x, y) -> bool`` (in 3-D
        ``((x0, x1), (y0, y1), (z0, z1))``, ``(x, y, z)``), evaluated at the quadrature points
        (the region's edge is resolved to the mesh size).
        """
        from skfem import LinearForm

        chi = _region_nd("region", region, self.dim)
        form = LinearForm(lambda v, w: chi(*w.x) * v)
        b = np.asarray(form.assemble(self.basis))[self.free]
        if not np.any(b):
            raise ValueError(f"region={region!r} holds no quadrature point of the mesh; pass a "
                             "larger region or refine the mesh")
        return b

    def mean(self, region: Region) -> np.ndarray:
        """Row ``c`` of the output ``z = c'y``, the mean of ``y`` over the region, shape (n,)."""
        from skfem import Functional

        chi = _region_nd("region", region, self.dim)
        area = Functional(lambda w: chi(*w.x)).assemble(self.basis)
        return self.indicator(region) / float(area)

    def interpolate(self, function: Callable[..., np.ndarray]) -> np.ndarray:
        """Nodal values ``function(x, y)`` (``function(x, y, z)`` in 3-D) at the free degrees of
        freedom, shape (n,)."""
        args = ", ".join(_AXES[:self.dim])
        values = np.asarray(function(*self.nodes.T), dtype=float)
        if values.size != self.n:
            raise ValueError(f"function({args}) returned {values.size} values (shape {values.shape}) at "
                             f"the {self.n} free nodes; return one value per node ({args} of shape "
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
        at_zero = np.asarray(ca.Function("N", [state], [value])(np.zeros(state.shape)), dtype=float)
        if not np.all(np.isfinite(at_zero)):
            raise ValueError(f"the nonlinearity (reaction) is not finite at w = 0 (got "
                             f"{at_zero.ravel()[~np.isfinite(at_zero.ravel())][0]}); the problem's f "
                             "must be finite at its set point; check the reaction")
        return ca.mtimes(_to_dm(self._mass), value)

    def boundary_control(self, name: str) -> np.ndarray:
        """``int_part phi_i ds``: the control operator of the boundary part ``name``, shape (n,).

        In ``M y' = -nu K y + B u`` it is the flux control ``nu du/dn = u`` on the part (with
        its Robin term, ``nu (du/dn + alpha u) = u``); the part must not be Dirichlet.
        """
        from skfem import LinearForm

        part = {q.name: q for q in self.parts}.get(name)
        if part is None:
            raise ValueError(f"boundary part {name!r} is not one of the space's parts "
                             f"{[q.name for q in self.parts]}; declare it in FESpace(parts=(BoundaryPart("
                             f"{name!r}, region),))")
        if part.condition == "dirichlet":
            raise ValueError(f"boundary part {name!r} is Dirichlet (its degrees of freedom are removed), so "
                             "a control there acts on nothing; pass condition='neumann' or 'robin'")
        b = LinearForm(lambda v, w: v).assemble(self._facet_basis(self._facets[0][name]))
        return np.asarray(b)[self.free]

    def boundary_measure(self, name: str) -> float:
        """The length (area in 3-D) of the boundary part ``name``."""
        from skfem import Functional

        facets = self._facets[0].get(name)
        if facets is None:
            raise ValueError(f"boundary part {name!r} is not one of the space's parts "
                             f"{[q.name for q in self.parts]}")
        return float(Functional(lambda w: 1.0 + 0.0 * w.x[0]).assemble(self._facet_basis(facets)))

    def eigenvalues(self, k: int = 6) -> np.ndarray:
        """The ``k`` smallest eigenvalues of ``K x = mu M x``, increasing: the Laplacian's with
        the space's boundary conditions (``mu >= 0``; shift-invert about -1, so a Neumann
        ``K``'s kernel is found too)."""
        import scipy.sparse.linalg as spla

        k = whole_number("k", k)
        if not 0 < k < self.n - 1:
            raise ValueError(f"k={k} eigenvalues of the n={self.n} space: pass 0 < k < {self.n - 1}")
        mu = spla.eigsh(self._stiffness, k=k, M=self._mass, sigma=-1.0, which="LM",
                        return_eigenvectors=False)
        return np.sort(mu)

    def dirichlet_eigenvalues(self, k: int = 6) -> np.ndarray:
        """The ``k`` smallest eigenvalues of ``K x = mu M x`` (the Laplacian's), increasing."""
        import scipy.sparse.linalg as spla

        k = whole_number("k", k)
        mu = spla.eigsh(self._stiffness, k=k, M=self._mass, sigma=0.0, which="LM",
                        return_eigenvectors=False)
        return np.sort(mu)


def _load_mesh(path: str) -> Any:
    """The triangle or tetrahedron mesh in ``path`` (scikit-fem's ``Mesh.load``, meshio)."""
    import os

    import skfem

    if os.path.isdir(path):
        raise IsADirectoryError(f"mesh file {path!r} is a directory; pass the path of a gmsh .msh or "
                                "another file meshio reads")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"mesh file {path!r} does not exist; pass the path of a gmsh .msh or "
                                "another file meshio reads")
    try:
        import meshio  # noqa: F401
    except ImportError:
        raise ImportError(f"reading the mesh file {path!r} needs meshio: pip install meshio") from None
    try:
        mesh = skfem.Mesh.load(path)
    except (Exception, SystemExit) as exc:  # meshio exits on an unknown format; errors of many types
        raise ValueError(f"mesh file {path!r} could not be read as a triangle or tetrahedron mesh "
                         f"({type(exc).__name__}: {exc})") from None
    if type(mesh).__name__ not in ("MeshTri1", "MeshTet1"):
        raise ValueError(f"mesh file {path!r} holds a {type(mesh).__name__}; only linear triangle "
                         "(MeshTri) and tetrahedron (MeshTet) meshes are supported")
    return mesh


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
    velocity : (bx, by) or (bx, by, bz), optional
        Constant advection velocity.
    control_regions : tuple of regions or boundary part names
        One control per entry: a region (its indicator, :meth:`FESpace.indicator`) or the
        name of one of the space's boundary parts (the flux control ``nu du/dn = u_j`` there,
        :meth:`FESpace.boundary_control`).
    output_region : region, optional
        The output is the mean over it; the cost is then
        ``output_weight z^2 + control_weight |u|^2`` (a state weight of rank one, as the
        low-rank Riccati solver needs), else ``int y^2 + control_weight |u|^2``.
    weights : (output_weight, control_weight)
        Default ``(10, 0.01)``.
    discount : float
    control_bounds : (lo, hi), optional
    initial_states : mapping of str to callable or array, optional
        Named initial states: a function ``(x, y) -> values`` (``(x, y, z)`` in 3-D;
        interpolated at the nodes,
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
    B = np.column_stack([space.boundary_control(r) if isinstance(r, str) else space.indicator(r)
                         for r in control_regions])
    rhs = rhs + ca.DM(B) @ u
    output = None
    if output_region is not None:
        output = ca.DM(space.mean(output_region)[None, :]) @ w
        cost = output_weight * ca.sumsqr(output) + control_weight * ca.sumsqr(u)
    else:
        cost = ca.dot(w, ca.mtimes(_to_dm(space._mass), w)) + control_weight * ca.sumsqr(u)
    if initial_states is not None and not isinstance(initial_states, Mapping):
        raise TypeError(f"initial_states must be a mapping of names to states (arrays of shape "
                        f"({space.n},)) or functions (x, y[, z]) -> values, got "
                        f"{type(initial_states).__name__}; e.g. {{'bump': lambda x, y: x * (1 - x)}}")
    states = {k: space.interpolate(v) if callable(v) else v
              for k, v in (initial_states or {}).items()}
    return Problem(state=w, control=u, rhs=rhs, cost=cost, output=output, discount=discount,
                   control_bounds=control_bounds, name=name, mesh=space, mass=space.mass(),
                   initial_states=states)
