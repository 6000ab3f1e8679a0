"""Tensor-product interpolation of grid values: multilinear and cubic Lagrange.

One set of numba kernels serves every use: evaluation at points, gradients, the sparse
interpolation matrix of a fixed policy, and the fused "interpolate at every foot and take
the minimum over the controls" loop of the semi-Lagrangian scheme (the paper, section 1),
which never stores one interpolation matrix per control.

Interpolants
------------
``"linear"``
    Multilinear on the cell holding the point (the paper's scheme): 2**l nodes, exact for
    affine functions, monotone.
``"cubic"``
    Tensor cubic Lagrange on the 4 nearest nodes per axis (the stencil is shifted inwards in
    the first and last cell): 4**l nodes, exact for tensor cubics, error O(dx**4),
    continuous but not monotone. Needs at least 4 nodes per axis.

Points outside the box are projected onto it first (componentwise clipping). A NaN
coordinate gives NaN (value, gradient, matrix row), never a read outside the values.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import itertools
import os
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable

import numba as nb
import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike

from problems.container import check_choice

from .grid import Grid, as_points

__all__ = ["INTERPOLATIONS", "Interpolator"]

INTERPOLATIONS = ("cubic", "linear")
_WIDTH = {"linear": 2, "cubic": 4}


@nb.njit(cache=True, inline="always")
def _axis_weights(x, lo, inv_dx, n, width, w, dw):
    """1-D weights (and d/dx) of the stencil holding ``x``; returns the stencil's first node.

    NaN ``x``: NaN weights on the first stencil (so every result is NaN, no stray read).
    """
    s = (x - lo) * inv_dx
    if s != s:
        for k in range(width):
            w[k] = np.nan
            dw[k] = np.nan
        return 0
    if s < 0.0:
        s = 0.0
    elif s > n - 1.0:
        s = n - 1.0
    i = int(np.floor(s))
    if i > n - 2:
        i = n - 2
    if width == 2:
        t = s - i
        w[0] = 1.0 - t
        w[1] = t
        dw[0] = -inv_dx
        dw[1] = inv_dx
        return i
    base = i - 1
    if base < 0:
        base = 0
    elif base > n - 4:
        base = n - 4
    t = s - base  # position in the stencil's nodes 0, 1, 2, 3
    a, b, c, d = t, t - 1.0, t - 2.0, t - 3.0
    w[0] = -b * c * d / 6.0
    w[1] = a * c * d / 2.0
    w[2] = -a * b * d / 2.0
    w[3] = a * b * c / 6.0
    dw[0] = -(c * d + b * d + b * c) / 6.0 * inv_dx
    dw[1] = (c * d + a * d + a * c) / 2.0 * inv_dx
    dw[2] = -(b * d + a * d + a * b) / 2.0 * inv_dx
    dw[3] = (b * c + a * c + a * b) / 6.0 * inv_dx
    return base


@nb.njit(cache=True, inline="always")
def _locate(x, lo, inv_dx, shape, strides, width, w, dw):
    """Flat index of the stencil's first node; 1-D weights per axis in ``w``, ``dw``."""
    first = 0
    for d in range(x.shape[0]):
        first += _axis_weights(x[d], lo[d], inv_dx[d], shape[d], width, w[d], dw[d]) * strides[d]
    return first


@nb.njit(cache=True, inline="always")
def _dot(w, v, b, width):
    if width == 4:
        return w[0] * v[b] + w[1] * v[b + 1] + w[2] * v[b + 2] + w[3] * v[b + 3]
    return w[0] * v[b] + w[1] * v[b + 1]


@nb.njit(cache=True, inline="always")
def _contract(values, first, offsets, w, width, buf):
    """Tensor-product interpolation: contract the stencil values axis by axis, last first.

    Stencil node ``c`` is ``first + offsets[c]`` (axis 0 the most significant digit, so
    the last axis is contiguous: ``offsets[width j + k] = offsets[width j] + k``).
    """
    l = w.shape[0]
    count = offsets.shape[0] // width
    wl = w[l - 1]
    for j in range(count):
        buf[j] = _dot(wl, values, first + offsets[j * width], width)
    for d in range(l - 2, -1, -1):
        count //= width
        wd = w[d]
        for j in range(count):
            buf[j] = _dot(wd, buf, j * width, width)
    return buf[0]


def _evaluate_kernel(width: int):
    """Values (or one partial derivative) of the interpolant at points, for one stencil width
    (a compile-time constant, as in :func:`_min_kernel`). :meth:`Interpolator.gradient`
    calls it; values at points go through the min kernel (:meth:`Interpolator._interpolate`)."""

    @nb.njit(cache=True, nogil=True)
    def kernel(values, X, lo, inv_dx, shape, strides, _width, offsets, deriv_axis, out, start,
               stop):
        # deriv_axis >= 0: partial derivative of the interpolant on that axis.
        l = X.shape[1]
        w = np.empty((l, width))
        dw = np.empty((l, width))
        buf = np.empty(offsets.shape[0] // width)
        for p in range(start, stop):
            first = _locate(X[p], lo, inv_dx, shape, strides, width, w, dw)
            if deriv_axis >= 0:
                for k in range(width):  # a loop: a slice assignment costs seconds of compile
                    w[deriv_axis, k] = dw[deriv_axis, k]
            out[p] = _contract(values, first, offsets, w, width, buf)

    return kernel


# Each kernel is a "block" over points [start, stop); :func:`_launch` runs blocks on threads.
_evaluate_cubic = _evaluate_kernel(4)
_evaluate_linear = _evaluate_kernel(2)


@nb.njit(cache=True, inline="always", fastmath={"contract"})
def _axis_weights_only(x, lo, inv_dx, n, width, w):
    """:func:`_axis_weights` without the derivative weights."""
    s = (x - lo) * inv_dx
    if s != s:
        for k in range(width):
            w[k] = np.nan
        return 0
    if s < 0.0:
        s = 0.0
    elif s > n - 1.0:
        s = n - 1.0
    i = int(s)  # s >= 0: the floor
    if i > n - 2:
        i = n - 2
    if width == 2:
        t = s - i
        w[0] = 1.0 - t
        w[1] = t
        return i
    base = i - 1
    if base < 0:
        base = 0
    elif base > n - 4:
        base = n - 4
    t = s - base
    a, b, c, d = t, t - 1.0, t - 2.0, t - 3.0
    bc = b * c
    ad = a * d
    w[0] = -bc * d * (1.0 / 6.0)
    w[1] = ad * c * 0.5
    w[2] = -ad * b * 0.5
    w[3] = a * bc * (1.0 / 6.0)
    return base


@nb.njit(cache=True, inline="always", fastmath={"contract"})
def _contract_leading(stencil, w, width, a, b):
    """Tensor-product interpolation of a gathered stencil, first axis first.

    ``stencil`` holds the width**l values in the order of ``offsets`` (axis 0 the most
    significant digit). Pass d replaces the values by their combination over axis d: width
    multiply-adds per output over contiguous runs of the array (SIMD lanes, no reduction),
    width**l + ... + width multiply-adds in all. ``a`` and ``b`` (width**(l-1) entries each)
    take the passes in turn. ``width`` must be a compile-time constant (see :func:`_min_kernel`).
    Written out per width: one loop over ``m < width`` reading ``w[d, m]`` ran 1.7x slower.
    """
    l = w.shape[0]
    n = stencil.shape[0] // width
    if width == 4:
        w0, w1, w2, w3 = w[0, 0], w[0, 1], w[0, 2], w[0, 3]
        for j in range(n):
            a[j] = (w0 * stencil[j] + w1 * stencil[j + n] + w2 * stencil[j + 2 * n]
                    + w3 * stencil[j + 3 * n])
        src, dst = a, b
        for d in range(1, l):
            n //= 4
            w0, w1, w2, w3 = w[d, 0], w[d, 1], w[d, 2], w[d, 3]
            for j in range(n):
                dst[j] = w0 * src[j] + w1 * src[j + n] + w2 * src[j + 2 * n] + w3 * src[j + 3 * n]
            src, dst = dst, src
        return src[0]
    w0, w1 = w[0, 0], w[0, 1]
    for j in range(n):
        a[j] = w0 * stencil[j] + w1 * stencil[j + n]
    src, dst = a, b
    for d in range(1, l):
        n //= 2
        w0, w1 = w[d, 0], w[d, 1]
        for j in range(n):
            dst[j] = w0 * src[j] + w1 * src[j + n]
        src, dst = dst, src
    return src[0]


@nb.njit(cache=True, inline="always")
def _around(k, step, K):
    """The controls less than ``step`` from control ``k``: ``[r0, r1)`` within ``[0, K)``."""
    return (k - step + 1 if k >= step else 0), (k + step if k + step < K else K)


@nb.njit(cache=True, inline="always")
def _inside(k, r0, r1, K):
    """Whether control ``k`` lies inside ``[r0, r1)``, not on an inner edge (an edge that is
    an end of the control set counts as inside)."""
    return r0 + (r0 > 0) <= k <= r1 - 1 - (r1 < K)


# The min kernel's stencil and pass buffers lie this many doubles (64 bytes) apart in one
# array: a store to one and a load from another a multiple of 4 KiB away would alias.
_PAD = 8


def _min_kernel(width: int, local: bool):
    """The fused min over the controls for one stencil width (a compile-time constant of the
    kernel: with a runtime width its loops ran 1.4x slower, cubic at l = 4), with the local
    search or (``local=False``: numba prunes its code) every control for every window."""

    @nb.njit(cache=True, nogil=True, fastmath={"contract"})
    def kernel(values, feet, costs, beta, geometry, current, window, out, buffers, start, stop):
        # Q(x_i, u_k) = beta * I[V](foot_ik) + cost_ik  (the paper, section 1), minimized over k.
        # NaN Q-values are skipped; a point whose Q-values are all NaN gets NaN and index -1.
        # geometry = (lo, inv_dx, shape, strides, width, offsets), out = (qmin, argmin, qcur).
        # window > 0 (local search, see min_over_controls): the controls current[i] +- window
        # and every step-th other one (step = 2 window + 1, from both ends of the set); on
        # each side of the window whose best sample lies in another valley, the controls less
        # than step from that sample; if the minimum is inside none of those ranges, the
        # controls less than step from it; every control only if the minimum is not inside
        # those either (or all are NaN).
        # Per pair: the 1-D weights of each axis, then the stencil contracted axis by axis
        # (_contract_leading).
        lo, inv_dx, shape, strides, _, offsets = geometry
        qmin, argmin, qcur = out
        # w: the 1-D weights; scratch: the stencil and the two pass buffers, _PAD apart;
        # ks, fs, cs: the local search's first controls, their feet and costs, gathered;
        # qs: their Q-values.
        w, scratch, ks, fs, cs, qs = buffers
        K, l = feet.shape[1], feet.shape[2]
        size = offsets.shape[0]
        rest = size // width
        stencil = scratch[:size]
        a = scratch[size + _PAD:size + _PAD + rest]
        b = scratch[size + 2 * _PAD + rest:size + 2 * _PAD + 2 * rest]
        step = 2 * window + 1
        cached = -1
        for i in range(start, stop):
            best = np.nan
            kbest = -1
            c = current[i]
            # Phase 0: the window and the step samples; 1 and 2: the controls less than step
            # from the best sample above (up) and below (down) the window, where that one
            # lies in another valley; 3: the controls less than step from the minimum; 4:
            # every control. One loop evaluates them all: each more copy of the evaluation
            # (inlined) cost about a second of compile time.
            phase = 0 if local and window > 0 and 0 <= c < K else 4
            k0, k1, mu = 0, K, 0
            up, down = -1, -1
            while phase < 5:
                gathered = False
                r0, m = 0, K
                if local and phase == 0:
                    gathered = True
                    k0 = c - window if c > window else 0
                    k1 = c + window + 1 if c + window + 1 < K else K
                    m = 0
                    for k in range(k0, k1):
                        ks[m] = k
                        m += 1
                    for k in range(K - 1 - (K - 1 - k1) // step * step, K, step):
                        ks[m] = k
                        m += 1
                    mu = m - (k1 - k0)
                    for k in range(0, k0, step):
                        ks[m] = k
                        m += 1
                    # Gathered before any arithmetic: independent loads, whose cache misses
                    # overlap (read between evaluations, each waited for the memory in
                    # turn: 2.2x the time per evaluation of a full sweep).
                    for j in range(m):
                        for d in range(l):
                            fs[j, d] = feet[i, ks[j], d]
                        cs[j] = costs[i, ks[j]]
                elif local and phase < 4:
                    r0, r1 = _around(up if phase == 1 else (down if phase == 2 else kbest),
                                     step, K)
                    m = r1 - r0
                src, src_costs = feet[i], costs[i]
                if local and gathered:
                    src, src_costs = fs, cs
                for j in range(m):
                    r = r0 + j  # the row of src, and its control
                    k = r
                    if local and gathered:
                        r = j
                        k = ks[j]
                    first = 0
                    for d in range(l):
                        first += _axis_weights_only(src[r, d], lo[d], inv_dx[d], shape[d], width,
                                                    w[d]) * strides[d]
                    if first != cached:  # gathered only when the stencil moved
                        cached = first
                        for t in range(size):
                            stencil[t] = values[first + offsets[t]]
                    q = beta * _contract_leading(stencil, w, width, a, b) + src_costs[r]
                    if local and gathered:
                        qs[j] = q
                    if q < best or (kbest < 0 and q == q):
                        best = q
                        kbest = k
                    if k == c:
                        qcur[i] = q
                if not local or phase == 4:
                    break
                if kbest < 0:  # every Q-value NaN so far
                    phase = 4
                    continue
                if phase == 0:
                    # Another valley on a side: its best sample is not the one next to the
                    # window (Q falls again farther out), or is lower than the window's edge
                    # on that side (Q falls beyond the edge). Seen at nodes on the box's
                    # boundary, where the projection of the feet onto the box makes Q
                    # two-valleyed in u: the lower valley 15-30 controls away, its samples
                    # on its walls above the window's minimum.
                    mw = k1 - k0
                    if mu > 0:
                        jb = mw
                        for j in range(mw + 1, mw + mu):
                            if qs[j] < qs[jb]:
                                jb = j
                        if jb > mw or qs[jb] < qs[mw - 1]:
                            up = ks[jb]
                    if m > mw + mu:
                        jb = m - 1
                        for j in range(m - 2, mw + mu - 1, -1):
                            if qs[j] < qs[jb]:
                                jb = j
                        if jb < m - 1 or qs[jb] < qs[0]:
                            down = ks[jb]
                if phase < 3:
                    nxt = phase + 1
                    if nxt == 1 and up < 0:
                        nxt = 2
                    if nxt == 2 and down < 0:
                        nxt = 3
                    if nxt < 3:
                        phase = nxt
                        continue
                    # Done when the minimum is inside the window or a valley searched (or on
                    # the end of the set).
                    inside = _inside(kbest, k0, k1, K)
                    for centre in (up, down):
                        if centre >= 0 and not inside:
                            e0, e1 = _around(centre, step, K)
                            inside = _inside(kbest, e0, e1, K)
                    phase = 5 if inside else 3
                else:
                    phase = 5 if _inside(kbest, r0, r0 + m, K) else 4
            qmin[i] = best
            argmin[i] = kbest

    return kernel


# Each compiled on first use; numba's cache keys a closure by its constants too.
_min_block_cubic = _min_kernel(4, local=False)
_min_block_linear = _min_kernel(2, local=False)
_local_block_cubic = _min_kernel(4, local=True)
_local_block_linear = _min_kernel(2, local=True)


def _min_block(kernel, width, values, feet, costs, beta, geometry, current, window, out, start,
               stop):
    """One block of a min kernel, with its own scratch arrays. Allocated here, not in the
    kernel: typing numba's first np.empty, max and min of a process made the cubic kernel's
    type inference take 0.52 s instead of 0.28-0.32 s in a fresh numba cache."""
    K, l = feet.shape[1], feet.shape[2]
    size = geometry[5].shape[0]
    buffers = (np.empty((l, width)), np.empty(size + 2 * (size // width) + 2 * _PAD),
               np.empty(K, dtype=np.int64), np.empty((K, l)), np.empty(K), np.empty(K))
    kernel(values, feet, costs, beta, geometry, current, window, out, buffers, start, stop)


def _axis_weights_numpy(x, lo, inv_dx, n, width):
    """:func:`_axis_weights` (without derivatives) for an array of coordinates ``x`` (p,):
    first stencil nodes (p,) and weights (p, width), the same operations in the same order
    (bitwise the same weights)."""
    s = (x - lo) * inv_dx
    nan = s != s
    s = np.where(s < 0.0, 0.0, np.where(s > n - 1.0, n - 1.0, s))
    i = np.minimum(np.floor(np.where(nan, 0.0, s)).astype(np.int64), n - 2)
    w = np.empty((x.shape[0], width))
    if width == 2:
        t = s - i
        w[:, 0] = 1.0 - t
        w[:, 1] = t
        base = i
    else:
        base = np.clip(i - 1, 0, n - 4)
        t = s - base
        a, b, c, d = t, t - 1.0, t - 2.0, t - 3.0
        w[:, 0] = -b * c * d / 6.0
        w[:, 1] = a * c * d / 2.0
        w[:, 2] = -a * b * d / 2.0
        w[:, 3] = a * b * c / 6.0
    w[nan] = np.nan
    return np.where(nan, 0, base), w


def _stencils(X, lo, inv_dx, shape, strides, width, offsets, cols, weights):
    """Rows of the interpolation matrix at the points X (p, l): node ``first + offsets[c]``,
    weight ``prod_d w[d, digit_d(c)]``. NumPy, not numba: one kernel less to compile in a
    fresh process."""
    p, l = X.shape
    first = np.zeros(p, dtype=np.int64)
    W = np.ones((p, 1))
    for d in range(l):
        base, w = _axis_weights_numpy(X[:, d], lo[d], inv_dx[d], int(shape[d]), width)
        first += base * strides[d]
        W = (W[:, :, None] * w[:, None, :]).reshape(p, -1)
    cols[:] = first[:, None] + offsets[None, :]
    weights[:] = W


# Below this many stencil-point operations a kernel runs serially: handing blocks to the
# thread pool costs tens of microseconds on an idle machine and milliseconds on a busy one.
PARALLEL_WORK = 1 << 20
# Blocks per thread: the threads take the next block as they finish one, which balances
# them when a core is shared with other jobs ...
BLOCKS_PER_THREAD = 16
# ... but blocks of at least this many operations (a Krylov product at 13^4 nodes, 7.3 M
# operations, ran 1.3x slower in 32 blocks than in 6).
BLOCK_WORK = 1 << 20


@functools.lru_cache(maxsize=None)
def _pool(threads: int, pid: int) -> ThreadPoolExecutor:
    """The kernels' threads; per process id, as a forked child has none of its parent's."""
    return ThreadPoolExecutor(max_workers=threads, thread_name_prefix="hjb-kernel")


def _launch(block, n: int, work: int, *args) -> None:
    """``block(*args, start, stop)`` over ``[0, n)``: one call, or blocks on threads.

    The kernels release the GIL (``nogil``), so ``numba.get_num_threads()`` threads (the
    caller and pool threads) run them in parallel, each taking the next block until none is
    left; no ``parallel=True`` driver is compiled (each cost seconds in a fresh numba
    cache). Each point is computed by one call whatever the blocks, so the values do not
    depend on the thread count.
    """
    if n == 0:
        return
    threads = nb.get_num_threads()
    if threads <= 1 or work < PARALLEL_WORK:
        block(*args, 0, n)
        return
    nblocks = min(n, threads * max(1, min(BLOCKS_PER_THREAD, work // (BLOCK_WORK * threads))))
    bounds = [(b * n // nblocks, (b + 1) * n // nblocks) for b in range(nblocks)]
    taken = itertools.count()  # next() is atomic under the GIL
    failed = []

    def run() -> None:
        for b in iter(taken.__next__, None):
            if b >= nblocks or failed:
                return
            try:
                block(*args, *bounds[b])
            except BaseException as exc:  # re-raised by the caller
                failed.append(exc)
                return

    helpers = [_pool(threads, os.getpid()).submit(run) for _ in range(threads - 1)]
    run()
    for helper in helpers:
        helper.result()
    if failed:
        raise failed[0]


@dataclass(frozen=True)
class Interpolator:
    """Interpolation of values on a :class:`Grid` with a fixed interpolant.

    Build it with :meth:`Interpolator.on`; all methods take values of shape (N,) (flat, C
    order) or ``grid.shape`` and points of shape (n, l), projected onto the box.
    """

    grid: Grid
    kind: str
    width: int
    lo: np.ndarray
    inv_dx: np.ndarray
    shape: np.ndarray
    strides: np.ndarray
    offsets: np.ndarray

    @classmethod
    def on(cls, grid: Grid, kind: str = "cubic") -> "Interpolator":
        """Interpolator of kind ``kind`` (one of :data:`INTERPOLATIONS`) on ``grid``."""
        check_choice("interpolation", kind, INTERPOLATIONS)
        width = _WIDTH[kind]
        if min(grid.shape) < width:
            other = [k for k, w in _WIDTH.items() if w <= min(grid.shape)]
            raise ValueError(
                f"interpolation={kind!r} needs at least {width} nodes per axis, grid.shape="
                f"{grid.shape}; refine the grid"
                + (f" or pass interpolation={other[0]!r}" if other else "")
            )
        if grid.size >= 2**62:
            raise ValueError(f"grid.shape={grid.shape} has {grid.size} nodes, beyond 64-bit "
                             "indexing; pass a coarser grid")
        shape = np.array(grid.shape, dtype=np.int64)
        strides = np.ones(grid.ndim, dtype=np.int64)
        for d in range(grid.ndim - 2, -1, -1):
            strides[d] = strides[d + 1] * shape[d + 1]
        digits = np.indices((width,) * grid.ndim).reshape(grid.ndim, -1)
        offsets = np.ascontiguousarray((digits * strides[:, None]).sum(axis=0), dtype=np.int64)
        return cls(
            grid=grid,
            kind=kind,
            width=width,
            lo=np.array(grid.lo, dtype=float),
            inv_dx=1.0 / np.array(grid.spacing, dtype=float),
            shape=shape,
            strides=strides,
            offsets=offsets,
        )

    @property
    def _args(self) -> tuple:
        return (self.lo, self.inv_dx, self.shape, self.strides, self.width, self.offsets)

    @property
    def _evaluate(self):
        """The evaluation kernel of this stencil width (the gradient's)."""
        return _evaluate_cubic if self.width == 4 else _evaluate_linear

    def _minimize(self, window: int):
        """The fused min-over-controls block of this stencil width: the local search's kernel
        for ``window > 0``, else the one over every control (all that values at points and
        a solve with fewer than 128 controls need; a third less to compile)."""
        if self.width == 4:
            kernel = _local_block_cubic if window > 0 else _min_block_cubic
        else:
            kernel = _local_block_linear if window > 0 else _min_block_linear
        return functools.partial(_min_block, kernel, self.width)

    @property
    def stencil_size(self) -> int:
        """Nodes per interpolation stencil, width**l."""
        return int(self.offsets.size)

    def _points(self, X: ArrayLike) -> np.ndarray:
        X = as_points(X)
        if X.ndim != 2 or X.shape[1] != self.grid.ndim:
            raise ValueError(
                f"X must have shape (n, {self.grid.ndim}), got {X.shape}; pass one point per row"
            )
        return np.ascontiguousarray(self.grid.clip(X))

    def _values(self, values: ArrayLike) -> np.ndarray:
        v = np.ascontiguousarray(np.asarray(values, dtype=float).reshape(-1))
        if not v.flags.writeable:  # a solution's frozen values: numba types a read-only
            v = v.copy()  # array apart, and compiled the kernel twice (1.2 s in a fresh process)
        if v.size != self.grid.size:
            raise ValueError(
                f"values must have {self.grid.size} entries (grid.shape={self.grid.shape}), "
                f"got shape {np.shape(values)}"
            )
        return v

    @staticmethod
    def _as_feet(X: np.ndarray) -> tuple:
        """Points ``X`` (n, l) as the min kernel's input of one control of zero cost: feet
        (n, 1, l), costs (n, 1), no current control (:meth:`_interpolate`)."""
        n = X.shape[0]
        return X[:, None, :], np.zeros((n, 1)), np.full(n, -1, dtype=np.int64)

    def _interpolate(self, v: np.ndarray, feet: tuple) -> np.ndarray:
        """Values at points (``_as_feet`` of X, C-contiguous and inside the box) by the min
        kernel over one control of zero cost (``1.0 * I + 0.0`` is ``I`` bitwise): a Krylov
        product at 13^4 nodes took 4.4-5.3 ms on one thread against 4.9-5.6 ms by the
        evaluation kernel, and a solve then needs no evaluation kernel (with fewer than 128
        controls, only the min kernel over every control)."""
        Y, costs, current = feet
        n = Y.shape[0]
        out = (np.empty(n), np.empty(n, dtype=np.int64), np.empty(n))
        _launch(self._minimize(0), n, n * self.stencil_size, v, Y, costs, 1.0, self._args,
                current, 0, out)
        return out[0]

    def __call__(self, values: ArrayLike, X: ArrayLike) -> np.ndarray:
        """Interpolant at points ``X`` (n, l) -> (n,)."""
        return self._interpolate(self._values(values), self._as_feet(self._points(X)))

    def gradient(self, values: ArrayLike, X: ArrayLike) -> np.ndarray:
        """Gradient of the interpolant at points ``X`` (n, l) -> (n, l).

        Piecewise polynomial: at cell faces the one-sided value of the cell holding the
        point (the cell to the right) is returned.
        """
        v, X = self._values(values), self._points(X)
        out = np.empty(X.shape)
        for d in range(self.grid.ndim):
            col = np.empty(X.shape[0])
            _launch(self._evaluate, X.shape[0],
                    X.shape[0] * self.stencil_size, v, X, *self._args, d, col)
            out[:, d] = col
        return out

    def matrix(self, X: ArrayLike) -> sp.csr_matrix:
        """Sparse interpolation matrix M (n, N) with ``M @ values = self(values, X)``."""
        X = self._points(X)
        n, ns = X.shape[0], self.stencil_size
        cols = np.empty((n, ns), dtype=np.int32 if self.grid.size < 2**31 else np.int64)
        weights = np.empty((n, ns))
        rows = max(1, (1 << 20) // ns)  # bounded temporaries
        for s in range(0, n, rows):
            _stencils(X[s:s + rows], *self._args, cols[s:s + rows], weights[s:s + rows])
        indptr = np.arange(0, n * ns + 1, ns, dtype=np.int32 if n * ns < 2**31 else np.int64)
        return sp.csr_matrix((weights.ravel(), cols.ravel(), indptr), shape=(n, self.grid.size))

    def at(self, X: ArrayLike) -> Callable[[np.ndarray], np.ndarray]:
        """Matrix-free interpolation at fixed points: ``values (N,) -> (n,)``.

        Cheaper than :meth:`matrix` in 3-D/4-D: the tensor stencil is contracted axis by
        axis (about ``1.3 width**l`` multiply-adds per point, no stored weights).
        """
        feet = self._as_feet(self._points(X))  # once, not per product

        def apply(values: np.ndarray) -> np.ndarray:
            return self._interpolate(np.ascontiguousarray(values, dtype=float), feet)

        return apply

    def min_over_controls(self, values: ArrayLike, feet: np.ndarray, costs: np.ndarray, beta: float,
                          current: np.ndarray | None = None, *, window: int = 0
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Minimum over k of ``beta * I[V](feet[:, k]) + costs[:, k]``.

        Parameters
        ----------
        values : ndarray, shape (N,)
        feet : ndarray, shape (n, K, l)
            Points, already inside the box.
        costs : ndarray, shape (n, K)
        beta : float
            Discount factor of one step, ``exp(-discount * dt)``.
        current : ndarray of int, shape (n,), optional
            A control index per point whose Q-value is returned as well.
        window : int, default 0
            0: every control. ``w > 0``: the controls ``current - w .. current + w`` (indices
            into the K controls, clipped) and every ``(2 w + 1)``-th other one (counted from
            both ends: the first and last control are always searched) first. On a side of
            the window whose best sample is not the one next to it, or is below the
            window's edge on that side (another valley), the controls less than ``2 w + 1``
            from that sample too. At points whose minimum so far lies on an inner edge of
            those ranges or outside them, then the controls less than ``2 w + 1`` from that
            minimum; and every control only where the minimum is on an inner edge of those
            too (or all are NaN). The result is at most the Q-value of every control
            searched. A lower valley on one side is missed only where the samples give no
            sign of it: the sample next to the window the lowest on that side and not below
            the window's edge (for a sorted 1-D control set; :func:`hjb.solve` confirms a
            converged policy over every control).

        Returns
        -------
        qmin : ndarray, shape (n,)
            NaN where every Q-value is NaN (e.g. a NaN foot).
        argmin : ndarray of int, shape (n,)
            -1 where ``qmin`` is NaN.
        qcurrent : ndarray, shape (n,)
            Q-value of ``current`` (NaN where ``current`` is not given).
        """
        v = self._values(values)
        feet = np.ascontiguousarray(feet, dtype=float)
        costs = np.ascontiguousarray(costs, dtype=float)
        n = feet.shape[0]
        if feet.ndim != 3 or feet.shape[2] != self.grid.ndim or costs.shape != feet.shape[:2]:
            raise ValueError(f"feet must have shape (n, K, {self.grid.ndim}) and costs (n, K), "
                             f"got {feet.shape} and {costs.shape}")
        cur = np.full(n, -1, dtype=np.int64) if current is None else np.asarray(current, np.int64)
        if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 0:
            raise ValueError(f"window={window!r} must be an int >= 0 (0: every control)")
        qmin = np.empty(n)
        argmin = np.empty(n, dtype=np.int64)
        qcur = np.full(n, np.nan)
        _launch(self._minimize(window), n, feet.shape[0] * feet.shape[1] * self.stencil_size,
                v, feet, costs, float(beta), self._args, cur, int(window), (qmin, argmin, qcur))
        return qmin, argmin, qcur


def _compile_kernels() -> None:
    """Compile the six kernels, or load them from numba's cache, by calling each on a
    4 x 4 grid with the argument types of every real call: per interpolant (the default
    first) the min over every control (values at points, a solve with fewer than 128
    controls), then the local search (more controls), then the gradients (feedback)."""
    grid = Grid.uniform([0.0, 0.0], [1.0, 1.0], [4, 4])
    values, X = np.zeros(grid.size), np.zeros((1, 2))
    feet, costs = np.zeros((1, 3, 2)), np.zeros((1, 3))
    interps = [Interpolator.on(grid, kind) for kind in ("cubic", "linear")]
    calls = [functools.partial(interp.min_over_controls, values, feet, costs, 1.0, window=window)
             for interp in interps for window in (0, 1)]
    calls += [functools.partial(interp.gradient, values, X) for interp in interps]
    for call in calls:
        with _cache_lock():
            call()
        # A pause, so a caller that waited for this kernel runs on before the next one's
        # type inference takes the GIL: the 0.01 s left of a small first solve after its
        # kernel was ready took 0.10-0.18 s without it.
        time.sleep(0.01)


@contextlib.contextmanager
def _cache_lock():
    """An exclusive lock (``flock``) shared by the processes that compile these kernels into
    the same numba cache, held while one kernel compiles: the others then load it from the
    cache instead of compiling it too. A study's Dask workers and its main process each
    import hjb, and compiled all six kernels at once in a fresh cache (three times the CPU
    of one compile, on 2 cores). No lock where flock or the temporary directory is not
    available: each process then compiles."""
    key = f"{os.path.dirname(os.path.abspath(__file__))}|{os.environ.get('NUMBA_CACHE_DIR', '')}"
    path = os.path.join(tempfile.gettempdir(),
                        f"hjb-compile-{hashlib.sha1(key.encode()).hexdigest()[:16]}.lock")
    try:
        import fcntl

        # read-only, not through a symbolic link: the file is only ever locked
        fd = os.open(path, os.O_RDONLY | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o666)
    except (ImportError, OSError):
        yield
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _compile_quietly() -> None:
    try:
        _compile_kernels()
    except Exception:  # noqa: BLE001 - the first real call compiles again and raises it
        pass


# Compiling the six kernels takes about 10 s of one core in a fresh numba cache (the first
# run after an install; 1.2-1.5 s of it the cubic kernel over every control, all that a
# solve with fewer than 128 controls needs) and 0.3 s to load them from it later. Import
# starts that on a thread, so it overlaps the user's own set-up (model, reduction, the
# steps phase of the first solve); a kernel called before it is ready waits for numba's
# compiler lock. Type inference holds the GIL, so the caller's Python code runs slower
# meanwhile. A fork waits for the thread, so no child inherits numba's compiler lock (or
# the cache lock) held.
_COMPILE = threading.Thread(target=_compile_quietly, name="hjb-compile", daemon=True)
if not nb.config.DISABLE_JIT:
    _COMPILE.start()
    os.register_at_fork(before=_COMPILE.join)
