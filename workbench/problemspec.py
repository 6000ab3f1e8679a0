"""A problem as a case field: a content fingerprint (the cache key) and its saved file's bytes.

CasADi expressions do not pickle on their own, and a worker on another machine cannot
import a user's script. :class:`ProblemSpec` therefore carries the problem itself, in the
one serialization of a problem, :func:`problems.io.problem_state` (the ``.npz`` + JSON
container of :func:`problems.save`: its expressions and parameters as one serialized
``casadi.Function``, the bounds, set point and initial states as arrays, the name, discount,
parameters and mesh as JSON). A worker rebuilds the problem with
:func:`problems.io.problem_from_state` (the same operations in the same order, so the same
numbers to the last bit). The fingerprint is :func:`problems.container.content_digest` of that
content: a case's cache key changes exactly when its problem does, whether the problem is
shipped or a user's, parametric or not. Nothing is pickled: the payload is the container's
bytes, and a rebuild checks them against the fingerprint.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

__all__ = ["ProblemSpec"]

_KIND = "Problem"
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
        SHA-256 (hex) of the problem's content, :func:`problems.container.content_digest`.
    payload : bytes
        The problem's container (the bytes :func:`problems.save` writes); not part of the
        case's identity (``metadata key=False``).
    """

    name: str
    fingerprint: str
    payload: bytes = field(default=b"", repr=False, compare=False, metadata={"key": False})

    @classmethod
    def from_problem(cls, problem: Any) -> "ProblemSpec":
        """The spec of ``problem`` (a :class:`problems.Problem`, parametric or not; its mesh a
        :class:`problems.Mesh1D`, :class:`problems.Mesh2D` or None)."""
        import problems
        from problems import problem_state
        from problems.container import container_bytes, content_digest

        if not isinstance(problem, problems.Problem):
            raise TypeError(f"problem must be a problems.Problem, got {type(problem).__name__}")
        meta, arrays = problem_state(problem, mesh=True)
        fingerprint = content_digest(_KIND, meta, arrays)
        _remember(fingerprint, problem)
        return cls(name=problem.name, fingerprint=fingerprint, payload=container_bytes(_KIND, meta, arrays))

    def content(self) -> tuple[dict, dict]:
        """``(meta, arrays)`` of the payload (:func:`problems.io.problem_state`), checked
        against the fingerprint; reads numbers only (no CasADi, no problem is built)."""
        from problems.container import container_from_bytes, content_digest

        if not self.payload:
            raise ValueError(f"problem {self.name!r} ({self.fingerprint[:12]}...) has no payload and "
                             "was not built in this process; make the spec with ProblemSpec.from_problem")
        what = f"the payload of problem {self.name!r}"
        try:
            _, _, meta, arrays = container_from_bytes(self.payload, _KIND, what)
        except ValueError as exc:
            raise ValueError(f"problem {self.name!r}: payload is corrupt ({exc})") from None
        if content_digest(_KIND, meta, arrays) != self.fingerprint:
            raise ValueError(f"problem {self.name!r}: payload does not match its fingerprint")
        return meta, arrays

    def build(self) -> Any:
        """The problem (memoized per process by fingerprint)."""
        if self.fingerprint in _BUILT:
            _BUILT.move_to_end(self.fingerprint)
            return _BUILT[self.fingerprint]
        from problems import problem_from_state

        problem = problem_from_state(*self.content())
        _remember(self.fingerprint, problem)
        return problem

    # What a report states about the problem, read from the payload (nothing is built).
    @property
    def n(self) -> int:
        """State dimension."""
        return int(self.content()[1]["set_point_y"].size)

    @property
    def discount(self) -> float:
        """Discount rate."""
        return float(self.content()[0]["discount"])

    @property
    def initial_states(self) -> dict:
        """The problem's initial states, ``{name: ndarray (n,)}``."""
        meta, arrays = self.content()
        return {k: arrays[f"x0_{i}"] for i, k in enumerate(meta["initial_states"])}
