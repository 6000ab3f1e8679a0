"""A problem as a case field: a content fingerprint (the cache key) and its saved file's bytes.

CasADi expressions do not pickle on their own, and a worker on another machine cannot
import a user's script. :class:`ProblemSpec` therefore carries the problem itself, in the
one serialization of a problem, :func:`problems.io.problem_state` (the ``.npz`` + JSON
container of :func:`problems.save`: its expressions and parameters as one serialized
``casadi.Function``, the bounds, set point and initial states as arrays, the name, discount,
parameters and mesh as JSON). A worker rebuilds the problem with
:func:`problems.io.problem_from_state` (the same operations in the same order, so the same
numbers to the last bit). The fingerprint is :func:`problems.container.content_digest` of that
content; the key is the digest without the initial states (``dynamics``) and each case adds
the digests of the states it uses: a case's cache key changes exactly when its problem or its
own states do, whether the problem is shipped or a user's, parametric or not. Nothing is pickled: the payload is the container's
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
        SHA-256 (hex) of the problem's content, :func:`problems.container.content_digest`
        (identifies the payload; not part of a case's key).
    payload : bytes
        The problem's container (the bytes :func:`problems.save` writes); not part of the
        case's identity (``metadata key=False``).
    dynamics : str
        The digest of the content without the initial states: the key. A case keys the
        states it uses itself (:meth:`state_keys`), so a study with another set of initial
        states reuses every case whose own states did not change. Default: the fingerprint.
    states : tuple of (name, digest)
        SHA-256 of each initial state's values (not part of the key).
    """

    name: str
    fingerprint: str = field(metadata={"key": False})
    payload: bytes = field(default=b"", repr=False, compare=False, metadata={"key": False})
    dynamics: str = ""
    states: tuple = field(default=(), repr=False, compare=False, metadata={"key": False})

    def __post_init__(self) -> None:
        if not self.dynamics:
            object.__setattr__(self, "dynamics", self.fingerprint)

    def state_keys(self, names: Any) -> tuple:
        """``((name, digest), ...)`` of the initial states ``names`` (a case's own states, in
        its key); empty for a spec made without a problem."""
        known = dict(self.states)
        return tuple((n, known[n]) for n in names if n in known)

    @classmethod
    def from_problem(cls, problem: Any) -> "ProblemSpec":
        """The spec of ``problem`` (a :class:`problems.Problem`, parametric or not; its mesh a
        :class:`problems.Mesh1D`, :class:`problems.Mesh2D` or None)."""
        import problems
        from problems import problem_state
        from problems.container import container_bytes, content_digest

        if not isinstance(problem, problems.Problem):
            raise TypeError(f"problem must be a problems.Problem, got {type(problem).__name__}")
        import hashlib

        import numpy as np

        meta, arrays = problem_state(problem, mesh=True)
        fingerprint = content_digest(_KIND, meta, arrays)
        dynamics = content_digest(_KIND, {k: v for k, v in meta.items() if k != "initial_states"},
                                  {k: v for k, v in arrays.items() if not k.startswith("x0_")})
        states = tuple((k, hashlib.sha256(np.ascontiguousarray(x, dtype=float).tobytes()).hexdigest())
                       for k, x in problem.initial_states.items())
        _remember(fingerprint, problem)
        return cls(name=problem.name, fingerprint=fingerprint, payload=container_bytes(_KIND, meta, arrays),
                   dynamics=dynamics, states=states)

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
