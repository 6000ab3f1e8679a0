"""One entry point for the four basis methods, by the names used in the paper's tables."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import problems
from problems.container import check_choice

from .balanced import balanced_truncation
from .basis import BASIS_METHODS, Basis
from .greedy import greedy_riccati_basis
from .pod import pod, pod_adjoint
from .riccati import riccati_basis

__all__ = ["compute_basis"]

_BUILDERS = {"POD": pod, "PODadj": pod_adjoint, "BT": balanced_truncation, "Ricc": riccati_basis}
# Beyond the paper's four (its options must include candidates=).
_OPTIONAL = {"RiccGreedy": greedy_riccati_basis}


def compute_basis(
    problem: problems.Problem,
    method: str,
    rank: int,
    *,
    options: Mapping[str, Any] | None = None,
) -> Basis:
    """Basis of size ``rank`` by ``method``, with the method's keyword ``options``.

    Parameters
    ----------
    problem : problems.Problem
    method : {'POD', 'PODadj', 'BT', 'Ricc', 'RiccGreedy'}
        :func:`reduction.pod`, :func:`reduction.pod_adjoint`,
        :func:`reduction.balanced_truncation`, :func:`reduction.riccati_basis`,
        :func:`reduction.greedy_riccati_basis` (needs ``options={'candidates': ...}``).
    rank : int
    options : mapping, optional
        Keyword arguments of that function (an unknown one raises ``TypeError``).

    Returns
    -------
    Basis
    """
    builders = {**_BUILDERS, **_OPTIONAL}
    check_choice("method", method, BASIS_METHODS, optional=tuple(_OPTIONAL))
    return builders[method](problem, rank, **dict(options or {}))
