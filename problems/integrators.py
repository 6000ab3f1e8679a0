"""Integrator plumbing for :func:`problems.simulate`: fast calls and a persistent Radau IIA.

* :class:`FastCall` evaluates a compiled CasADi function through its zero-copy buffer
  interface (``Function.buffer``): about 1.5 microseconds per call instead of about 60 for
  ``Function.__call__`` with NumPy arguments, which dominates explicit Euler and small
  implicit steps.
* :class:`HeldRadau` integrates ``y' = f(y, u)`` with ``u`` held constant on consecutive
  intervals (a zero-order hold), or with an open-loop ``u(t)`` evaluated at the stages, by
  the 3-stage Radau IIA method of order 5 with the error control, simplified Newton
  iteration and dense output of SciPy's ``Radau`` (Hairer and Wanner, *Solving ODEs II*,
  section IV.8). It is set up once per closed loop: the step size, the Jacobian and its LU
  factors carry over from one hold interval to the next, so the integrator never restarts
  (a one-step method needs no history, so a jump of ``u`` at an interval boundary costs only
  a fresh ``f``). Steps are ``tau / 2^j`` on an interval of length ``tau``, so equal
  intervals use the same few step sizes, each factorized once while the Jacobian is kept.
  The Jacobian is the sparse AD ``f_y`` (SuperLU) above :data:`DENSE_MAX` states, dense
  LAPACK below. Memory: the LU factors of up to 32 step sizes, linear in ``n`` for banded
  Jacobians (about 12 MB of factors per step size for the 2-D showcase at n = 10^4).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import scipy.linalg
import scipy.linalg.lapack
import scipy.sparse
import scipy.sparse.linalg

__all__ = ["FastCall", "SparseJacobian", "HeldRadau", "DENSE_MAX"]

#: States up to which the implicit steps use dense LAPACK LU (SuperLU above).
DENSE_MAX = 200


class FastCall:
    """Repeated evaluation of a :class:`casadi.Function` with dense inputs, no copies in.

    ``FastCall(fn)(a, b, ...)`` writes the inputs into preallocated buffers, runs the
    function and returns its first output as a dense vector in column-major order (a view
    that the next call overwrites; copy it to keep it). Structural zeros of the output are
    filled in; inputs must be dense (as the symbols of a :class:`problems.Problem` are).

    Parameters
    ----------
    fn : casadi.Function
    """

    def __init__(self, fn: ca.Function) -> None:
        self.fn = fn
        self._buffer, self._trigger = fn.buffer()
        for i in range(fn.n_in()):
            if fn.nnz_in(i) != fn.numel_in(i):
                raise ValueError(f"input {i} of {fn.name()} is sparse; FastCall needs dense inputs")
        self._args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self._res = np.zeros(fn.nnz_out(0))
        self._dense = None
        if fn.nnz_out(0) != fn.numel_out(0):
            self._dense = np.zeros(fn.numel_out(0))
            self._where = np.asarray(fn.sparsity_out(0).find(), dtype=np.intp)
        for i, a in enumerate(self._args):
            self._buffer.set_arg(i, memoryview(a))
        self._buffer.set_res(0, memoryview(self._res))

    def __call__(self, *args) -> np.ndarray:
        for a, x in zip(self._args, args):
            a[:] = x.reshape(-1) if isinstance(x, np.ndarray) else x  # column-major input = C order of (cols, rows)
        self._trigger()
        if self._dense is None:
            return self._res
        self._dense[self._where] = self._res
        return self._dense


class SparseJacobian:
    """``(y, u) -> f_y(y, u)`` as a ``scipy.sparse.csc_matrix`` with CasADi's sparsity
    pattern (no dense intermediate), or as a dense ndarray if ``dense``."""

    def __init__(self, fn: ca.Function, *, dense: bool) -> None:
        self._buffer, self._trigger = fn.buffer()
        self._args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self._data = np.zeros(fn.nnz_out(0))
        for i, a in enumerate(self._args):
            self._buffer.set_arg(i, memoryview(a))
        self._buffer.set_res(0, memoryview(self._data))
        sp = fn.sparsity_out(0)
        colind, row = sp.get_ccs()
        self._indptr = np.asarray(colind, dtype=np.int32)
        self._indices = np.asarray(row, dtype=np.int32)
        self.shape = sp.shape
        self.dense = dense

    def __call__(self, y: np.ndarray, u: np.ndarray):
        self._args[0][:] = y
        self._args[1][:] = u
        self._trigger()
        data = self._data.copy()
        J = scipy.sparse.csc_matrix((data, self._indices, self._indptr), shape=self.shape)
        return J.toarray() if self.dense else J


# Radau IIA (order 5) constants, as in SciPy's Radau: nodes C, error weights E, the
# eigendecomposition A^-1 = T diag(MU_REAL, MU_COMPLEX, conj) T^-1, dense-output matrix P.
_S6 = 6**0.5
_C = np.array([(4 - _S6) / 10, (4 + _S6) / 10, 1.0])
_E = np.array([-13 - 7 * _S6, -13 + 7 * _S6, -1.0]) / 3
_MU_REAL = 3 + 3 ** (2 / 3) - 3 ** (1 / 3)
_MU_COMPLEX = 3 + 0.5 * (3 ** (1 / 3) - 3 ** (2 / 3)) - 0.5j * (3 ** (5 / 6) + 3 ** (7 / 6))
_T = np.array([[0.09443876248897524, -0.14125529502095421, 0.03002919410514742],
               [0.25021312296533332, 0.20412935229379994, -0.38294211275726192],
               [1.0, 1.0, 0.0]])
_TI = np.array([[4.17871859155190428, 0.32768282076106237, 0.52337644549944951],
                [-4.17871859155190428, -0.32768282076106237, 0.47662355450055044],
                [0.50287263494578682, -2.57192694985560522, 0.59603920482822492]])
_TI_REAL = _TI[0]
_TI_COMPLEX = _TI[1] + 1j * _TI[2]
_P = np.array([[13 / 3 + 7 * _S6 / 3, -23 / 3 - 22 * _S6 / 3, 10 / 3 + 5 * _S6],
               [13 / 3 - 7 * _S6 / 3, -23 / 3 + 22 * _S6 / 3, 10 / 3 - 5 * _S6],
               [1 / 3, -8 / 3, 10 / 3]])
_POWERS = np.array([[1.0], [2.0], [3.0]])  # x -> (x, x^2, x^3) of the dense output
_DGETRS, _ZGETRS = scipy.linalg.lapack.dgetrs, scipy.linalg.lapack.zgetrs
_NEWTON_MAXITER = 6
_MIN_FACTOR, _MAX_FACTOR = 0.2, 10.0


def _rms(x: np.ndarray) -> float:
    v = x.reshape(-1)
    return math.sqrt(float(v @ v) / v.size)


class HeldRadau:
    """Radau IIA for ``y' = f(y, u)`` with ``u`` held on consecutive intervals.

    Steps are ``tau / 2^j`` on an interval of length ``tau``: halving on rejection keeps the
    steps aligned with the interval's end, doubling waits for an aligned position, and the
    LU factors of the few levels in use are kept until the Jacobian is renewed.

    Parameters
    ----------
    functions : problems.ProblemFunctions
        Uses ``f``, ``f.map(3)`` and ``f_y``.
    n, m : int
        State and control sizes.
    rtol, atol : float
        Local error tolerances (SciPy's weighted RMS norm).
    mass : scipy.sparse matrix or ndarray, shape (n, n), optional
        Constant mass matrix M of ``M y' = f(y, u)`` (Hairer and Wanner's RADAU5 with a mass
        matrix: the iteration matrices are ``(mu / h) M - J``, M multiplies the stage
        increments in the Newton residual and the error estimate). Default the identity.
    mass_solve : callable, optional
        ``b -> M^{-1} b``, used for the initial step size and Newton's initial guess after a
        jump of u; required with ``mass``.
    rhs : casadi.Function, optional
        ``(y, u) -> f``, evaluated instead of ``functions.f`` (the same function, computed
        more cheaply: :attr:`problems.splitting.AffineSplit.function`).
    """

    def __init__(self, functions, n: int, m: int, *, rtol: float, atol: float,
                 mass=None, mass_solve=None, rhs: ca.Function | None = None) -> None:
        self.n, self.m = n, m
        self.mass = mass
        self._mass_solve = mass_solve
        if mass is not None:
            self._M = np.asarray(mass.toarray() if scipy.sparse.issparse(mass) else mass) \
                if n <= DENSE_MAX else scipy.sparse.csc_matrix(mass)
        self.rtol, self.atol = float(rtol), float(atol)
        self.dense = n <= DENSE_MAX
        # Renew the Jacobian after a step whose Newton rate exceeds this (Hairer's THET:
        # larger when factorizations are expensive).
        self._theta = 1e-3 if self.dense else 0.1
        # Newton's first iteration may already count as converged, by the contraction rate
        # of the last step (Hairer and Wanner's RADAU5; SciPy's Radau always iterates at
        # least twice); only where solves are expensive (sparse LU): 7 % fewer iterations
        # in bench_simulate.py's n = 10^4 loop
        self._faccon = None
        self._first_test = not self.dense
        # factorized step levels kept (least recently used dropped): more than one hold
        # interval visits (it cycles through them, so a smaller LRU cache misses every time:
        # at n = 10^5 in 1-D about 20 levels, 264 factorizations in 10 intervals with 16)
        self._cache = 32
        f = functions.f if rhs is None else rhs
        self._f = FastCall(f)
        self._f3 = FastCall(f.map(3))
        self._jac = SparseJacobian(functions.f_y, dense=self.dense)
        self.newton_tol = max(10 * np.finfo(float).eps / self.rtol, min(0.03, self.rtol**0.5))
        self.h = None  # desired step size
        self.h_old = None
        self.error_old = None
        self.J = None
        self.current_jac = False
        self._lu: dict = {}  # step size -> (solve_real, solve_complex), for the current J
        self._poly = None  # (y_old, Q, h) of the last accepted step, for Newton's initial guess
        self._f_end = None  # f at the end of the last step (with that step's u)
        self._after_jump = None  # (first accepted step, scaled jump of f) after the last jump
        self.nfev = self.njev = self.nlu = self.nsteps = self.nrejected = 0

    # -- linear algebra -----------------------------------------------------------------
    def _factor(self, h: float):
        lu = self._lu.get(h)
        if lu is not None:
            if next(reversed(self._lu)) != h:
                self._lu[h] = self._lu.pop(h)  # most recently used last
            return lu
        if len(self._lu) >= self._cache:
            del self._lu[next(iter(self._lu))]  # the least recently used
        self.nlu += 2
        if self.dense:
            eye = np.eye(self.n) if self.mass is None else self._M
            lu, piv = scipy.linalg.lu_factor(_MU_REAL / h * eye - self.J, check_finite=False)
            real = lambda b, lu=lu, piv=piv: _DGETRS(lu, piv, b)[0]  # noqa: E731
            lu, piv = scipy.linalg.lu_factor(_MU_COMPLEX / h * eye - self.J, check_finite=False)
            cplx = lambda b, lu=lu, piv=piv: _ZGETRS(lu, piv, b)[0]  # noqa: E731
        else:
            eye = scipy.sparse.eye(self.n, format="csc") if self.mass is None else self._M
            # minimum degree on A + A' (PDE Jacobians are structurally near symmetric): about
            # half the fill of SuperLU's default COLAMD on a 2-D Laplacian. With a mass matrix
            # (finite elements, unstructured node numbering) partial pivoting destroys that
            # order (135 s for one complex factorization at n = 12033), so there SuperLU's
            # symmetric mode: the diagonal pivot unless it is below 0.1 of its column's largest
            # (the iteration matrices are dominated by (mu / h) M, symmetric positive
            # definite): 20 % less fill and 20-30 % faster solves than COLAMD there
            options = ({"permc_spec": "MMD_AT_PLUS_A"} if self.mass is None else
                       {"permc_spec": "MMD_AT_PLUS_A", "diag_pivot_thresh": 0.1,
                        "options": {"SymmetricMode": True}})
            real = scipy.sparse.linalg.splu(((_MU_REAL / h) * eye - self.J).tocsc(),
                                            **options).solve
            cplx = scipy.sparse.linalg.splu(((_MU_COMPLEX / h) * eye - self.J).tocsc(),
                                            **options).solve
        self._lu[h] = (real, cplx)
        return self._lu[h]

    def _fun(self, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        self.nfev += 1
        return self._f(y, u).copy()

    def _new_jacobian(self, y: np.ndarray, u: np.ndarray) -> None:
        self.njev += 1
        self.J = self._jac(y, u)
        self.current_jac = True
        self._lu = {}

    # -- stepping -----------------------------------------------------------------------
    def _initial_step(self, y: np.ndarray, f: np.ndarray, u: np.ndarray, tau: float) -> float:
        # SciPy's select_initial_step for an error estimator of order 3
        scale = self.atol + np.abs(y) * self.rtol
        if self.mass is not None:
            f = self._mass_solve(f)  # the velocity y' = M^{-1} f
        d0, d1 = _rms(y / scale), _rms(f / scale)
        h0 = 1e-6 if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
        h0 = min(h0, tau)
        f1 = self._fun(y + h0 * f, u)
        d2 = _rms((f1 - f) / scale) / h0
        if d1 <= 1e-15 and d2 <= 1e-15:
            h1 = max(1e-6, h0 * 1e-3)
        else:
            h1 = (0.01 / max(d1, d2)) ** 0.25
        return min(100 * h0, h1, tau)

    def _newton(self, y, u3, h, Z0, scale, lu):
        M_real, M_complex = _MU_REAL / h, _MU_COMPLEX / h
        faccon = None
        if self._faccon is not None:  # Hairer's FACCON, relaxed once per step
            faccon = self._faccon = max(self._faccon, np.finfo(float).eps) ** 0.8
        W = _TI @ Z0
        Z = Z0
        dW = np.empty_like(W)
        dW_norm_old = rate = None
        converged = False
        for k in range(_NEWTON_MAXITER):
            self.nfev += 3
            F = self._f3(y + Z, u3(y + Z) if callable(u3) else u3).reshape(3, self.n)
            if not math.isfinite(F.sum()):
                break
            if self.mass is None:
                f_real = _TI_REAL @ F - M_real * W[0]
                f_complex = _TI_COMPLEX @ F - M_complex * (W[1] + 1j * W[2])
            else:
                f_real = _TI_REAL @ F - M_real * (self._M @ W[0])
                f_complex = _TI_COMPLEX @ F - M_complex * (self._M @ W[1] + 1j * (self._M @ W[2]))
            dW[0] = lu[0](f_real)
            dc = lu[1](f_complex)
            dW[1], dW[2] = dc.real, dc.imag
            dW_norm = _rms(dW / scale)
            if dW_norm_old is not None:
                rate = dW_norm / dW_norm_old
            if rate is not None and (
                rate >= 1 or rate ** (_NEWTON_MAXITER - k) / (1 - rate) * dW_norm > self.newton_tol
            ):
                break
            W += dW
            Z = _T @ W
            if dW_norm == 0 or rate is not None and rate / (1 - rate) * dW_norm < self.newton_tol:
                converged = True
                break
            if k == 0 and faccon is not None and faccon * dW_norm < self.newton_tol:
                converged = True  # RADAU5's test of the first iteration, by the last rate
                break
            dW_norm_old = dW_norm
        if self._first_test and converged and rate is not None and rate < 1:
            self._faccon = rate / (1 - rate)
        return converged, k + 1, Z, rate

    def _predict(self, h: float, error_norm: float) -> float:
        if error_norm == 0:  # an exact step (e.g. linear dynamics with a constant control)
            return np.inf    # the caller caps the growth at _MAX_FACTOR
        if self.error_old is None or self.h_old is None or self.error_old == 0:
            multiplier = 1.0
        else:
            multiplier = h / self.h_old * (self.error_old / error_norm) ** 0.25
        return min(1.0, multiplier) * error_norm**-0.25

    @staticmethod
    def _level(tau: float, h: float) -> int:
        """Smallest ``j >= 0`` with ``tau / 2^j <= h``."""
        return max(0, math.ceil(math.log2(tau / h) - 1e-9)) if h < tau else 0

    def advance(
        self, y: np.ndarray, u, tau: float, offsets: np.ndarray, *, t0: float = 0.0,
        feedback: bool = False,
    ) -> tuple[np.ndarray, int, str]:
        """Integrate over ``[0, tau]`` from ``y`` with ``u`` held; states at ``offsets``.

        Parameters
        ----------
        y : ndarray, shape (n,)
        u : ndarray, shape (m,), or callable
            The control held on the interval, or an open-loop control ``u(t) -> (m,)`` of the
            absolute time, evaluated at the stages (``f(y, u(t))`` is then non-autonomous).
        tau : float
            Interval length.
        offsets : ndarray, shape (k,)
            Increasing times in ``(0, tau]`` (relative to the interval's start), the last
            equal to ``tau``.
        t0 : float
            Absolute start time (for the minimal step and messages).
        feedback : bool
            ``u`` is a continuous feedback ``u(t, y) -> (m,)`` of the absolute time and the
            state, evaluated at every stage state in every Newton iteration (the iteration
            matrix keeps ``f_y`` alone, as SciPy's Radau does for a feedback).

        Returns
        -------
        Y : ndarray, shape (k, n)
        status : int
            0 success, -1 failure (``Y`` is NaN from the failure on).
        message : str
        """
        if feedback:
            law = u
            at = lambda s, y=None: np.asarray(law(t0 + s, y), dtype=float).reshape(self.m)  # noqa: E731
            stages = lambda s, h: (lambda Y: np.array(  # noqa: E731
                [at(s + c * h, Y[i]) for i, c in enumerate(_C)]))
        elif callable(u):
            control = u
            at = lambda s: np.asarray(control(t0 + s), dtype=float).reshape(self.m)  # noqa: E731
            stages = lambda s, h: np.array([at(s + c * h) for c in _C])  # noqa: E731
        else:
            held = np.asarray(u, dtype=float).reshape(self.m)
            held3 = np.tile(held, (3, 1))
            at = lambda s: held  # noqa: E731
            stages = lambda s, h: held3  # noqa: E731
        y = np.array(y, dtype=float)
        out = np.full((len(offsets), self.n), np.nan)
        f = self._fun(y, at(0.0, y) if feedback else at(0.0))
        if not math.isfinite(f.sum()):
            return out, -1, f"f(y, u) is not finite at t={t0:.6g}"
        if self.J is None:
            self._new_jacobian(y, at(0.0, y) if feedback else at(0.0))
        if self.h is None:
            self.h = self._initial_step(y, f, at(0.0, y) if feedback else at(0.0), tau)
        jump = None if self._f_end is None else f - self._f_end  # f's jump with u
        jump_norm = 0.0 if jump is None else _rms(jump / (self.atol + np.abs(y) * self.rtol))
        if jump_norm > 1 and self._after_jump is not None:
            # start where the last jump's first step was accepted, scaled to this jump (the
            # local error grows with it) instead of being rejected down from the last step
            h_first, norm_first = self._after_jump
            self.h = min(self.h, h_first * (norm_first / jump_norm) ** 0.25)
        first = jump_norm > 1  # record this interval's first accepted step
        min_step = 10 * np.spacing(t0 + tau)
        level = self._level(tau, self.h / 0.8)  # up to 25 % above the desired step
        pos, j, rejected = 0, 0, False  # position: pos steps of tau / 2^level done
        while pos < 2**level:
            h = tau / 2**level
            if h < min_step:
                return out, -1, (f"Radau's step size fell below {min_step:.2g} at "
                                 f"t={t0 + pos * h:.6g} (the solution is too stiff or blows up)")
            t = pos * h
            lu = self._factor(h)
            if self._poly is None:
                Z0 = np.zeros((3, self.n))
            else:  # extrapolate the last step's collocation polynomial
                y_prev, Q, h_prev = self._poly
                x = 1.0 + h * _C / h_prev
                Z0 = (y_prev[:, None] + Q @ (x ** _POWERS)).T - y
                if pos == 0 and jump is not None:
                    Z0 += (h * _C)[:, None] * (jump if self.mass is None else self._mass_solve(jump))
            scale = self.atol + np.abs(y) * self.rtol
            converged, n_iter, Z, rate = self._newton(y, stages(t, h), h, Z0, scale, lu)
            if not converged:
                if not self.current_jac:
                    self._new_jacobian(y, at(t, y) if feedback else at(t))
                    continue
                level, pos = level + 1, 2 * pos
                self.h = 0.5 * h
                self.nrejected += 1
                continue
            y_new = y + Z[-1]
            ZE = (_E @ Z) / h
            if self.mass is not None:
                ZE = self._M @ ZE
            error = lu[0](f + ZE)
            scale = self.atol + np.maximum(np.abs(y), np.abs(y_new)) * self.rtol
            error_norm = _rms(error / scale)
            safety = 0.9 * (2 * _NEWTON_MAXITER + 1) / (2 * _NEWTON_MAXITER + n_iter)
            if rejected and error_norm > 1:
                ye = y + error
                error = lu[0](self._fun(ye, at(t, ye) if feedback else at(t)) + ZE)
                error_norm = _rms(error / scale)
            if error_norm > 1:
                self.h = h * max(_MIN_FACTOR, safety * self._predict(h, error_norm))
                finer = max(level + 1, self._level(tau, self.h))
                pos, level = pos * 2 ** (finer - level), finer
                rejected = True
                self.nrejected += 1
                continue
            # accepted
            self.h = h * min(_MAX_FACTOR, safety * self._predict(h, error_norm))
            self.h_old, self.error_old = h, error_norm
            Q = Z.T @ _P
            pos += 1
            t_new = tau if pos == 2**level else pos * h
            j_end = j
            while j_end < len(offsets) and offsets[j_end] <= t_new + 1e-12 * tau:
                j_end += 1
            if j_end > j:
                x = (offsets[j:j_end] - t) / h
                out[j:j_end] = y + (Q @ (x ** _POWERS)).T
                if j_end == len(offsets) and pos == 2**level:
                    out[-1] = y_new
                j = j_end
            f = self._fun(y_new, at(t_new, y_new) if feedback else at(t_new))
            if not math.isfinite(y_new.sum()) or not math.isfinite(f.sum()):
                return out, -1, f"Radau produced non-finite states at t={t0 + t_new:.6g}"
            if n_iter > 2 and rate > self._theta:
                self._new_jacobian(y_new, at(t_new, y_new) if feedback else at(t_new))
            else:
                self.current_jac = False
            self._poly = (y, Q, h)
            self._f_end = f
            if first:
                self._after_jump, first = (h, jump_norm), False
            self.nsteps += 1
            y, rejected = y_new, False
            # next level: finer at once, coarser only where the coarser grid is aligned
            want = self._level(tau, self.h / 0.8)
            while want < level and pos % 2 == 0:
                level, pos = level - 1, pos // 2
            if want > level:
                pos, level = pos * 2 ** (want - level), want
        return out, 0, "reached the end of the interval"
