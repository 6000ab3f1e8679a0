"""One semi-Lagrangian time step: feet ``x + dt f(x, u)`` and running costs, for all controls.

The scheme (the paper, section 1) needs, for every node x_i and control u_k, the foot y_ik
of one step of length dt and the discounted running cost c_ik over that step:

``"euler"`` (the paper's scheme)
    ``y = x + dt f(x, u)``, ``c = dt g(x, u)``; consistency O(dt).
``"heun"``
    ``y1 = x + dt f(x, u)``, ``y = x + dt/2 (f(x, u) + f(y1, u))`` and the trapezoidal rule
    ``c = dt/2 (g(x, u) + exp(-lambda dt) g(y, u))`` for the discounted cost integral;
    consistency O(dt**2) (the control is held constant over the step).

Feet leaving the box are projected onto it (componentwise clipping), i.e. the value outside
is extended constantly along the normals. Characteristics of a stabilizing feedback point
into the box, so this only affects a layer near outflow boundaries.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Callable

import numpy as np

from problems.container import check_choice, one_blas_thread

from .grid import Grid

__all__ = ["SCHEMES", "call_f", "call_g", "velocities", "steps", "step_block", "chunks",
           "blockwise", "keep_freed_memory", "policy_feet"]

SCHEMES = ("heun", "euler")

# Rows (node-control pairs) per call of f and g: as fast per pair as 2**17 rows (measured
# 130-320 ns per pair for the benchmark's f and g, single-threaded BLAS) with 4x smaller
# temporaries. Note: a multithreaded BLAS on a busy 2-core machine made these small
# (n, l) @ (l, l) products 10-40x slower; run with OPENBLAS_NUM_THREADS=1 there.
PAIRS_PER_CHUNK = 1 << 15


# glibc's malloc hands a freed block at or above its mmap threshold straight back to the
# system, and trims the heap's top beyond its trim threshold. Both start at 128 KiB and adapt
# upwards: to the size of a freed mmapped block (at most 32 MiB) and twice that. Until some
# freed block is larger than a solve's per-block temporaries (ours and those inside the
# user's f and g, 1-20 MB per block), each of them is faulted in again page by page: two
# passes of the steps at 13^4 nodes and 441 controls took 1.3 million minor page faults and
# 4.7 s of system time (33 000 and 0.55 s after). Freeing one block of 32 MiB raises both
# thresholds to their adaptive maxima, glibc's own rule, and freed temporaries are reused.
# (A user's MALLOC_*_ environment settings switch the adaptation off and are kept; other
# allocators ignore this.)
_HEADROOM_BYTES = (32 << 20) - (8 << 10)


def keep_freed_memory() -> None:
    """Let the C allocator keep freed blocks of up to 32 MiB for reuse (see above).

    Allocates and frees one untouched block (no page is faulted in); idempotent.
    """
    np.empty(_HEADROOM_BYTES, dtype=np.uint8)


def _where_bad(arr: np.ndarray) -> int:
    bad = ~np.isfinite(arr)
    if bad.ndim > 1:
        bad = bad.any(axis=tuple(range(1, bad.ndim)))
    return int(np.flatnonzero(bad)[0])


def _called(name: str, fn: Callable, X: np.ndarray, U: np.ndarray):
    """``fn(X, U)``; a shape or type error inside it is re-raised with the shapes passed."""
    try:
        return fn(X, U)
    except (ValueError, TypeError, IndexError) as err:
        raise type(err)(
            f"{name}(X, U) failed for X of shape {X.shape} and U of shape {U.shape}: {err}; "
            f"{name} must take X with one column per state and U with one column per control "
            "(check the width of controls)"
        ) from err


def _real(name: str, value) -> np.ndarray:
    if np.iscomplexobj(value):
        raise TypeError(f"{name}(X, U) returned complex values; {name} must return real numbers "
                        f"(take the real part inside {name})")
    return np.asarray(value, dtype=float)


def call_f(f: Callable, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """``f(X, U)`` checked to have shape (n, l) and finite entries."""
    F = _real("f", _called("f", f, X, U))
    if F.shape != X.shape:
        raise ValueError(
            f"f(X, U) returned shape {F.shape} for X of shape {X.shape} and U of shape "
            f"{U.shape}; f must return one velocity per row, shape {X.shape}"
        )
    if not np.all(np.isfinite(F)):
        i = _where_bad(F)
        raise ValueError(
            f"f(X, U) returned {F[i].tolist()} (non-finite) at X={X[i].tolist()}, "
            f"U={U[i].tolist()}; f must be finite on the box and one step beyond"
        )
    return F


def call_g(g: Callable, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """``g(X, U)`` checked to have shape (n,) and finite entries."""
    G = _real("g", _called("g", g, X, U))
    if G.shape != (X.shape[0],):
        raise ValueError(
            f"g(X, U) returned shape {G.shape} for X of shape {X.shape} and U of shape "
            f"{U.shape}; g must return one cost per row, shape ({X.shape[0]},)"
        )
    if not np.all(np.isfinite(G)):
        i = _where_bad(G)
        raise ValueError(
            f"g(X, U) returned {G[i]} (non-finite) at X={X[i].tolist()}, U={U[i].tolist()}; "
            "g must be finite on the box and one step beyond"
        )
    return G


def chunks(n: int, K: int):
    """Slices of ``PAIRS_PER_CHUNK // K`` points (at least one): the blocks of every f/g call.

    The solver's stored and recomputing modes call f and g on exactly these blocks, so both
    see bitwise the same feet and costs.
    """
    rows = max(1, PAIRS_PER_CHUNK // K)
    for s in range(0, n, rows):
        yield slice(s, min(n, s + rows))


def blockwise(work: Callable[[slice], object], blocks: list[slice], workers: int = 1) -> list:
    """``[work(s) for s in blocks]``, on ``workers`` threads (results in the blocks' order).

    NumPy (and BLAS) release the GIL inside their operations on large arrays, so a
    vectorized f and g run in parallel: 1.86x on two threads for the feet and costs at 13^4
    nodes and 441 controls. BLAS is held to one thread meanwhile (its own threads on the
    same cores made the two workers no faster than one: 2.48 s against 2.35 s). Each block
    is still computed by one call, so the values do not depend on ``workers``. The first
    failing block's exception (in block order) is raised, and blocks not yet started are
    cancelled.
    """
    if workers <= 1 or len(blocks) < 2:
        return [work(s) for s in blocks]
    with one_blas_thread():
        pool = ThreadPoolExecutor(max_workers=min(workers, len(blocks)),
                                  thread_name_prefix="hjb-steps")
        try:
            futures = [pool.submit(work, s) for s in blocks]
            return [future.result() for future in futures]
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _pairs(X: np.ndarray, controls: np.ndarray):
    """All (x, u) pairs of a block of points, x-major: shapes (n K, l) and (n K, m)."""
    K = controls.shape[0]
    return np.repeat(X, K, axis=0), np.tile(controls, (X.shape[0], 1))


def _no_check() -> None:
    return None


# NumPy reduces the short axis of an (n, l) array 5-10x slower than a column at a time:
# these helpers work column by column (same values).
def _column_max_abs(A: np.ndarray) -> np.ndarray:
    """``np.abs(A).max(axis=0)`` of an (n, l) array, one column at a time."""
    return np.array([np.abs(A[:, j]).max() for j in range(A.shape[1])])


def _rows_outside(Y: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> int:
    """Rows of Y (n, l) with an entry below ``lo`` or above ``hi``."""
    bad = (Y[:, 0] < lo[0]) | (Y[:, 0] > hi[0])
    for j in range(1, Y.shape[1]):
        bad |= Y[:, j] < lo[j]
        bad |= Y[:, j] > hi[j]
    return int(np.count_nonzero(bad))


def velocities(f: Callable, X: np.ndarray, controls: np.ndarray, *, store: bool = True,
               check: Callable[[], None] = _no_check, workers: int = 1
               ) -> tuple[np.ndarray | None, np.ndarray]:
    """``f`` at every point and control, shape (n, K, l), and its largest ``|f_j|`` per axis.

    With ``store=False`` only the largest ``|f_j|`` is computed (the first item is None).
    ``check()`` is called before each block (the solver's time limit); ``workers``: threads
    calling f on separate blocks (:func:`blockwise`).
    """
    n, l = X.shape
    K = controls.shape[0]
    F = np.empty((n, K, l)) if store else None

    def block(s: slice) -> np.ndarray:
        check()
        XX, UU = _pairs(X[s], controls)
        Fs = call_f(f, XX, UU)
        if store:
            F[s] = Fs.reshape(-1, K, l)
        return _column_max_abs(Fs)

    speed = np.zeros(l)
    for block_speed in blockwise(block, list(chunks(n, K)), workers):
        speed = np.maximum(speed, block_speed)
    return F, speed


def step_block(f: Callable, g: Callable, X: np.ndarray, controls: np.ndarray, lo: np.ndarray,
               hi: np.ndarray, *, dt: float, beta: float, scheme: str,
               F0: np.ndarray | None = None, out: tuple[np.ndarray, np.ndarray] | None = None
               ) -> tuple[np.ndarray, np.ndarray, int]:
    """Feet (n, K, l), costs (n, K) of one block of points and how many feet left the box.

    ``F0``: ``f`` at the block's pairs, shape (n K, l), if already known. ``out``: C-contiguous
    arrays of shapes (n, K, l) and (n, K) to write the feet and costs into (the feet's may
    be ``F0``'s memory).
    """
    n, l = X.shape
    K = controls.shape[0]
    XX, UU = _pairs(X, controls)
    if F0 is None:
        F0 = call_f(f, XX, UU)
    G0 = call_g(g, XX, UU)
    Y = np.empty((n * K, l)) if out is None else out[0].reshape(n * K, l)
    C = np.empty(n * K) if out is None else out[1].reshape(n * K)
    _advance(f, XX, UU, F0, dt=dt, scheme=scheme, out=Y)
    if scheme == "euler":
        np.multiply(dt, G0, out=C)
    else:
        T = np.multiply(beta, call_g(g, Y, UU))
        T += G0  # G0 + beta G1: addition and multiplication commute bitwise
        np.multiply(0.5 * dt, T, out=C)  # trapezoidal rule
    outside = _rows_outside(Y, lo, hi)
    _project(Y, lo, hi)
    return Y.reshape(n, K, l), C.reshape(n, K), outside


def _advance(f: Callable, XX: np.ndarray, UU: np.ndarray, F0: np.ndarray, *, dt: float,
             scheme: str, out: np.ndarray) -> None:
    """The feet of the pairs (XX, UU), shape (p, l), before the projection, into ``out``.

    The same operations, in the same order, as ``XX + dt F0`` (Euler) or
    ``XX + dt * 0.5 * (F0 + F1)`` (Heun), without the temporaries: bitwise those values.
    """
    if scheme == "euler":
        np.multiply(dt, F0, out=out)
        np.add(XX, out, out=out)
    else:
        S = np.add(F0, call_f(f, XX + dt * F0, UU))  # ours to overwrite (f's may be shared)
        S *= dt * 0.5
        np.add(XX, S, out=out)


def _project(Y: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
    """Clip the points Y (p, l) onto the box in place."""
    for j in range(Y.shape[1]):  # np.clip a column at a time: the same values, 4x faster at l = 4
        np.clip(Y[:, j], lo[j], hi[j], out=Y[:, j])


def policy_feet(f: Callable, X: np.ndarray, U: np.ndarray, lo: np.ndarray, hi: np.ndarray, *,
                dt: float, scheme: str) -> np.ndarray:
    """Feet of one step from each point with its own control, projected onto the box.

    Parameters
    ----------
    f : callable
        Dynamics ``f(X, U) -> (n, l)``.
    X : ndarray, shape (n, l)
    U : ndarray, shape (n, m)
        One control per point.
    lo, hi : ndarray, shape (l,)
        The box.
    dt : float
    scheme : str
        One of :data:`SCHEMES`.

    Returns
    -------
    ndarray, shape (n, l)
        The operations of :func:`step_block` on these pairs. They are bitwise its feet
        where ``f`` computes each row from that row alone, in the same way for any number
        of rows.

    Raises
    ------
    ValueError
        For an unknown ``scheme``, X and U with different numbers of rows, or ``f``
        returning the wrong shape or non-finite values.
    """
    check_choice("scheme", scheme, SCHEMES)
    X = np.ascontiguousarray(X, dtype=float)
    U = np.ascontiguousarray(U, dtype=float)
    if X.ndim != 2 or U.ndim != 2 or X.shape[0] != U.shape[0]:
        raise ValueError(f"X (n, l) and U (n, m) must have one row per point, got shapes "
                         f"{X.shape} and {U.shape}")
    Y = np.empty_like(X)
    _advance(f, X, U, call_f(f, X, U), dt=dt, scheme=scheme, out=Y)
    _project(Y, np.asarray(lo, dtype=float), np.asarray(hi, dtype=float))
    return Y


def steps(
    f: Callable,
    g: Callable,
    X: np.ndarray,
    controls: np.ndarray,
    grid: Grid,
    *,
    dt: float,
    discount: float,
    scheme: str,
    velocities: np.ndarray | None = None,
    count_outside: bool = False,
    check: Callable[[], None] = _no_check,
    workers: int = 1,
):
    """Feet and running costs of one step from each point with each control.

    Parameters
    ----------
    f, g : callable
        Dynamics ``f(X, U) -> (n, l)`` and running cost ``g(X, U) -> (n,)``.
    X : ndarray, shape (n, l)
        Start points.
    controls : ndarray, shape (K, m)
    grid : Grid
        Feet are projected onto its box.
    dt, discount : float
    scheme : str
        One of :data:`SCHEMES`.
    velocities : ndarray, shape (n, K, l), optional
        ``f`` at the points and controls (from :func:`velocities`); overwritten by the feet.
    count_outside : bool
        Also return how many feet left the box (before the projection).
    check : callable
        Called before each block (the solver's time limit).
    workers : int, default 1
        Threads calling f and g on separate blocks (:func:`blockwise`); f and g must be
        safe to call from several threads at once if it is above 1.

    Returns
    -------
    feet : ndarray, shape (n, K, l)
    costs : ndarray, shape (n, K)
    outside : int
        Only with ``count_outside``: node-control pairs whose foot was projected.
    """
    n, l = X.shape
    K = controls.shape[0]
    feet = np.empty((n, K, l)) if velocities is None else velocities
    costs = np.empty((n, K))
    beta = float(np.exp(-discount * dt))
    lo, hi = np.array(grid.lo), np.array(grid.hi)

    def block(s: slice) -> int:
        check()
        F0 = None if velocities is None else feet[s].reshape(-1, l)
        return step_block(f, g, X[s], controls, lo, hi, dt=dt, beta=beta, scheme=scheme,
                          F0=F0, out=(feet[s], costs[s]))[2]

    outside = sum(blockwise(block, list(chunks(n, K)), workers))
    return (feet, costs, outside) if count_outside else (feet, costs)
