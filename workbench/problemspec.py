"""A problem as a case field: a content fingerprint (the cache key) and a picklable payload.

CasADi expressions do not pickle on their own, and a worker on another machine cannot
import a user's script. :class:`ProblemSpec` therefore carries the problem itself: its
expressions as one serialized ``casadi.Function`` ``(y, u) -> (f, g, h)`` plus the numbers
of the :class:`problems.Problem` (discount, bounds, set point, mesh, initial states). A
worker rebuilds the problem from it (the same operations in the same order, so the same
numbers to the last bit). The fingerprint is the SHA-256 of that content: a case's cache
key changes exactly when its problem does, whether the problem is shipped or a user's.
"""

from __future__ import annotations

import hashlib
import pickle
import zlib
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

__all__ = ["ProblemSpec"]

# Problems built or registered in this process, by fingerprint (a Problem is immutable).
_BUILT: OrderedDict = OrderedDict()
_KEEP = 8


def _remember(fingerprint: str, problem: Any) -> None:
    _BUILT[fingerprint] = problem
    _BUILT.move_to_end(fingerprint)
    while len(_BUILT) > _KEEP:
        _BUILT.popitem(last=False)


@dataclass(frozen=True)
class ProblemSpec:
    """A :class:`problems.Problem` that pickles: name, content fingerprint, payload.

    Build it with :meth:`from_problem`; :meth:`build` returns the problem (the registered
    object in the process that made the spec, a rebuilt copy in a worker).

    Attributes
    ----------
    name : str
        ``problem.name``.
    fingerprint : str
        SHA-256 (hex) of the serialized expressions and numbers.
    payload : bytes
        The compressed content; not part of the case's identity (``metadata key=False``).
    """

    name: str
    fingerprint: str
    payload: bytes = field(default=b"", repr=False, compare=False, metadata={"key": False})

    @classmethod
    def from_problem(cls, problem: Any) -> "ProblemSpec":
        """The spec of ``problem`` (a :class:`problems.Problem`)."""
        import casadi as ca
        import numpy as np

        import problems

        if not isinstance(problem, problems.Problem):
            raise TypeError(f"problem must be a problems.Problem, got {type(problem).__name__}")
        y, u = problem.state, problem.control
        empty = (ca.SX if isinstance(y, ca.SX) else ca.MX)(0, 1)
        out = problem.output if problem.output is not None else empty
        fn = ca.Function("problem", [y, u], [problem.rhs, problem.cost, out])
        lo, hi = problem.control_bounds
        ys, us = problem.set_point
        try:
            mesh = pickle.dumps(problem.mesh, protocol=4)
        except Exception as exc:  # noqa: BLE001 - any unpicklable mesh gets the same advice
            raise TypeError(f"problem.mesh of type {type(problem.mesh).__name__} does not pickle "
                            f"({exc}); pass a problems.Mesh1D / Mesh2D or mesh=None") from None
        content = dict(
            function=fn.serialize(), kind="SX" if isinstance(y, ca.SX) else "MX",
            n=problem.n, m=problem.m, has_output=problem.output is not None,
            discount=float(problem.discount), lo=np.asarray(lo).tolist(), hi=np.asarray(hi).tolist(),
            y_star=np.asarray(ys).tolist(), u_star=np.asarray(us).tolist(), name=problem.name,
            mesh=mesh,
            initial_states=[(k, np.asarray(v, dtype=float).tobytes()) for k, v in problem.initial_states.items()],
        )
        raw = pickle.dumps(content, protocol=4)
        fingerprint = hashlib.sha256(raw).hexdigest()
        _remember(fingerprint, problem)
        return cls(name=problem.name, fingerprint=fingerprint, payload=zlib.compress(raw, 6))

    def build(self) -> Any:
        """The problem (memoized per process by fingerprint)."""
        if self.fingerprint in _BUILT:
            _BUILT.move_to_end(self.fingerprint)
            return _BUILT[self.fingerprint]
        if not self.payload:
            raise ValueError(f"problem {self.name!r} ({self.fingerprint[:12]}...) has no payload and "
                             "was not built in this process; make the spec with ProblemSpec.from_problem")
        import casadi as ca
        import numpy as np

        import problems
        from problems.safeload import deserialize_function

        try:
            raw = zlib.decompress(self.payload)
        except zlib.error as exc:
            raise ValueError(f"problem {self.name!r}: payload is corrupt ({exc})") from None
        if hashlib.sha256(raw).hexdigest() != self.fingerprint:
            raise ValueError(f"problem {self.name!r}: payload does not match its fingerprint")
        c = pickle.loads(raw)
        fn = deserialize_function(c["function"])  # plain SX/MX only (never loads code)
        sym = ca.SX if c["kind"] == "SX" else ca.MX
        y, u = sym.sym("y", c["n"]), sym.sym("u", c["m"])
        rhs, cost, out = fn(y, u)
        problem = problems.Problem(
            state=y, control=u, rhs=rhs, cost=cost, output=out if c["has_output"] else None,
            discount=c["discount"], control_bounds=(np.array(c["lo"]), np.array(c["hi"])),
            set_point=(np.array(c["y_star"]), np.array(c["u_star"])), name=c["name"],
            mesh=pickle.loads(c["mesh"]),
            initial_states={k: np.frombuffer(v, dtype=float).copy() for k, v in c["initial_states"]},
        )
        _remember(self.fingerprint, problem)
        return problem
