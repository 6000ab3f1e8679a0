"""Parametric problems: CasADi parameter symbols with a default and a range.

A :class:`~problems.Problem` built with ``parameters=(Parameter(...), ...)`` may use those
symbols in ``rhs``, ``cost`` and ``output`` (e.g. the diffusion coefficient and the advection
coefficient of Burgers, :func:`parametric_burgers`). Its compiled functions, and so every
NumPy method, linearization, simulation and reduction of it, take the parameters at their
defaults; the expressions keep them symbolic. Two ways to leave the defaults:

* :meth:`Problem.at` ``(nu=0.25)``: the non-parametric problem with the values substituted
  (bitwise the problem built with that value, when it is built the same way);
* :meth:`Problem.augmented`: the non-parametric problem in the state ``(y, p)`` with
  ``p' = 0``, whose trajectories from ``(x, p0)`` are those of the problem at ``p0``. A
  reduced model of it (``reduction.project`` of a parametric problem) keeps ``p`` as
  reduced coordinates next to ``W'y``, so ``hjb.solve`` and ``hjb.solve_polynomial`` solve
  one HJB over the whole parameter range, and its feedback takes ``(x, p)``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .problem import Problem

__all__ = ["Parameter", "check_parameters", "parametric_burgers", "PARAMETRIC_BURGERS"]

_Symbolic = (ca.SX, ca.MX)
#: Parameters :func:`parametric_burgers` can make symbolic.
PARAMETRIC_BURGERS = ("nu", "coefficient")


@dataclass(frozen=True, eq=False)
class Parameter:
    """A scalar parameter of a problem: a CasADi symbol, its default and its range.

    Attributes
    ----------
    name : str
        Keyword of :meth:`Problem.at` (a Python identifier).
    symbol : casadi.SX or casadi.MX
        Pure scalar symbol used in the problem's expressions (same kind as the state).
    default : float
        Value of the compiled functions, inside ``bounds``.
    bounds : (float, float)
        Finite range ``lo <= hi`` of the values a study or a parametric HJB covers.
    """

    name: str
    symbol: Any = field(repr=False)
    default: float
    bounds: tuple[float, float]

    def __post_init__(self) -> None:
        if not (isinstance(self.name, str) and self.name.isidentifier()):
            raise ValueError(f"name={self.name!r} must be a Python identifier (it is a keyword of "
                             f"Problem.at)")
        sym = self.symbol
        if not (isinstance(sym, _Symbolic) and sym.is_valid_input() and sym.numel() == 1
                and sym.nnz() == 1):
            raise TypeError(f"symbol of parameter {self.name!r} must be a pure scalar CasADi "
                            f"symbol such as ca.SX.sym({self.name!r}), got {type(sym).__name__} "
                            f"of shape {getattr(sym, 'shape', None)}")
        try:
            lo, hi = (float(b) for b in self.bounds)
            default = float(self.default)
        except (TypeError, ValueError):
            raise TypeError(f"parameter {self.name!r}: default must be a number and bounds a pair "
                            f"(lo, hi), got {self.default!r} and {self.bounds!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise ValueError(f"bounds={self.bounds!r} of parameter {self.name!r} must be finite "
                             f"with lo <= hi")
        if not lo <= default <= hi:
            raise ValueError(f"default={default!r} of parameter {self.name!r} lies outside its "
                             f"bounds [{lo:g}, {hi:g}]; widen the bounds or move the default")
        object.__setattr__(self, "default", default)
        object.__setattr__(self, "bounds", (lo, hi))


def check_parameters(parameters: Any, kind: type, state: Any = None,
                     control: Any = None) -> tuple[Parameter, ...]:
    """Validated parameters of a problem whose symbols are of ``kind`` (SX or MX).

    A parameter's symbol must be none of the state's or the control's symbols (it would be
    substituted by its default and drop out of the dynamics), nor another parameter's.
    """
    if parameters is None:
        return ()
    if isinstance(parameters, Parameter) or not isinstance(parameters, Sequence):
        raise TypeError(f"parameters must be a tuple of problems.Parameter, got "
                        f"{type(parameters).__name__}")
    out = tuple(parameters)
    for p in out:
        if not isinstance(p, Parameter):
            raise TypeError(f"parameters must be problems.Parameter objects, got {type(p).__name__}")
        if not isinstance(p.symbol, kind):
            raise TypeError(f"parameter {p.name!r} is a {type(p.symbol).__name__} symbol but the "
                            f"state is {kind.__name__}; use the same kind")
    names = [p.name for p in out]
    if len(set(names)) != len(names):
        raise ValueError(f"parameter names must be distinct, got {names}")
    for i, p in enumerate(out):
        for what, sym in (("state", state), ("control", control)):
            if sym is not None and ca.depends_on(sym, p.symbol):
                k = next(j for j in range(sym.numel()) if ca.depends_on(sym[j], p.symbol))
                raise ValueError(
                    f"parameter {p.name!r} has the symbol {p.symbol} of the {what} "
                    f"({what}[{k}]); a parameter needs its own symbol, e.g. "
                    f"ca.{kind.__name__}.sym({p.name!r})"
                )
        for q in out[:i]:
            if ca.depends_on(q.symbol, p.symbol):
                raise ValueError(f"parameters {q.name!r} and {p.name!r} share the symbol "
                                 f"{p.symbol}; give each parameter its own symbol")
    return out


def symbols(parameters: tuple[Parameter, ...]):
    """The parameters' symbols as one column (empty for none)."""
    return ca.vertcat(*[p.symbol for p in parameters])


def substitute(exprs: list, parameters: tuple[Parameter, ...], values: Sequence[float]) -> list:
    """``exprs`` (None entries kept) with the parameter symbols replaced by ``values``."""
    if not parameters:
        return list(exprs)
    syms = [p.symbol for p in parameters]
    vals = [type(p.symbol)(float(v)) for p, v in zip(parameters, values)]
    present = [e for e in exprs if e is not None]
    done = iter(ca.substitute(present, syms, vals))
    return [None if e is None else next(done) for e in exprs]


def parameter_values(problem: "Problem", values: Mapping[str, Any]) -> list[float]:
    """Every parameter's value: the given ones (checked against the bounds), else defaults."""
    names = [p.name for p in problem.parameters]
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise ValueError(f"problem {problem.name!r} has no parameters {unknown}; its parameters "
                         f"are {names}")
    out = []
    for p in problem.parameters:
        v = values.get(p.name, p.default)
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise TypeError(f"{p.name}={v!r} must be a number") from None
        lo, hi = p.bounds
        if not (math.isfinite(v) and lo <= v <= hi):
            raise ValueError(f"{p.name}={v!r} lies outside the parameter's bounds [{lo:g}, {hi:g}]; "
                             f"pass a value inside, or declare wider bounds")
        out.append(v)
    return out


def at(problem: "Problem", values: Mapping[str, Any]) -> "Problem":
    """:meth:`Problem.at`: the non-parametric problem with the values substituted."""
    if not problem.parameters:
        if values:
            raise ValueError(f"problem {problem.name!r} has no parameters, got {sorted(values)}")
        return problem
    vals = parameter_values(problem, values)
    rhs, cost, output = substitute([problem.rhs, problem.cost, problem.output],
                                   problem.parameters, vals)
    label = ", ".join(f"{p.name}={v:g}" for p, v in zip(problem.parameters, vals))
    return replace(problem, rhs=rhs, cost=cost, output=output, parameters=(),
                   name=f"{problem.name}[{label}]")


def augmented(problem: "Problem") -> "Problem":
    """:meth:`Problem.augmented`: the problem in ``(y, p)`` with ``p' = 0``."""
    from .problem import Problem

    if not problem.parameters:
        return problem
    params = problem.parameters
    q, n = len(params), problem.n
    kind = type(problem.state)
    p0 = np.array([p.default for p in params])
    if kind is ca.SX:  # vertcat of SX symbols is a valid input: no substitution needed
        state = ca.vertcat(problem.state, symbols(params))
        rhs, cost, output = problem.rhs, problem.cost, problem.output
    else:
        state = ca.MX.sym("yp", n + q)
        old = [problem.state] + [p.symbol for p in params]
        new = [state[:n]] + [state[n + i] for i in range(q)]
        exprs = [e for e in (problem.rhs, problem.cost, problem.output) if e is not None]
        subs = iter(ca.substitute(exprs, old, new))
        rhs, cost = next(subs), next(subs)
        output = next(subs) if problem.output is not None else None
    rhs = ca.vertcat(rhs, kind(q, 1))
    ys, us = problem.set_point
    states = {k: np.concatenate([x, p0]) for k, x in problem.initial_states.items()}
    mass = None
    if problem.mass is not None:  # the parameters' rows: p' = 0 with unit mass
        import scipy.sparse as sp

        mass = sp.block_diag([sp.csc_array(problem.mass), sp.identity(q)], format="csc")
    return Problem(
        state=state, control=problem.control, rhs=rhs, cost=cost, output=output,
        discount=problem.discount, control_bounds=problem.control_bounds,
        set_point=(np.concatenate([ys, p0]), us), name=f"{problem.name}[augmented]",
        mesh=None, initial_states=states, mass=mass,
    )


def parametric_burgers(
    n: int = 61,
    *,
    nu: tuple[float, float] | None = (0.1, 0.3),
    coefficient: tuple[float, float] | None = None,
    default_nu: float = 0.2,
    default_coefficient: float = 5.0,
    **options: Any,
) -> "Problem":
    """:func:`problems.burgers` with the diffusion ``nu`` and/or the coefficient of ``w w_x``
    as parameters.

    Parameters
    ----------
    n : int
    nu, coefficient : (lo, hi) or None
        Range of each parameter; None keeps it a number (its default).
    default_nu, default_coefficient : float
        Defaults (the paper's 0.2 and 5).
    **options
        Every other keyword of :func:`problems.burgers` (``stencil``, ``control_region``,
        ``output_weight``, ...).

    Returns
    -------
    Problem
        ``parametric_burgers(nu=(a, b)).at(nu=v)`` has the same f, g and h, bitwise, as
        ``problems.burgers(nu=v)``.
    """
    import inspect

    from .library import _burgers_problem, _check_diffusion, burgers

    # burgers' keywords other than those that can be parameters, with their defaults
    defaults = {k: v.default for k, v in inspect.signature(burgers).parameters.items()
                if v.kind is inspect.Parameter.KEYWORD_ONLY and k not in PARAMETRIC_BURGERS}
    unknown = sorted(set(options) - set(defaults))
    if unknown:
        raise TypeError(f"parametric_burgers() got unexpected keywords {unknown}; the options of "
                        f"problems.burgers are {list(defaults)}")
    params = []
    if nu is not None:
        lo, hi = nu
        _check_diffusion(float(lo))
        params.append(Parameter("nu", ca.SX.sym("nu"), default_nu, (lo, hi)))
    if coefficient is not None:
        params.append(Parameter("coefficient", ca.SX.sym("coefficient"), default_coefficient,
                                coefficient))
    nu_ = params[0].symbol if nu is not None else _check_diffusion(default_nu)
    c_ = params[-1].symbol if coefficient is not None else float(default_coefficient)
    return _burgers_problem(n, nu_, c_, parameters=tuple(params), **{**defaults, **options})
