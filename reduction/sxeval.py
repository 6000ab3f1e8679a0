"""Vectorized NumPy evaluation of a small CasADi SX function at many points.

CasADi's ``Function.map`` runs its virtual machine point by point. :func:`numpy_function`
instead turns the function's instruction list into straight-line Python code run once per
block of points, each instruction one NumPy ufunc call on the whole block (``out=`` buffers,
no allocation per instruction): the same operations in the same order (elementary functions
may differ from CasADi's in the last bit), and much faster for functions of up to a few
hundred instructions at many points (``benchmarks/bench_deim.py``). Functions with an operation that has no NumPy counterpart
here (calls, free parameters) give ``None``: evaluate those with CasADi.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.special

__all__ = ["NumpyFunction", "numpy_function", "call_points"]

# Columns per block: the work registers of a block stay in cache.
_BLOCK = 8192


def _if_else_zero(c, x, out):
    out[...] = np.where(np.not_equal(c, 0.0), x, 0.0)  # c or x may alias out
    return out


def _twice(x, out):
    return np.multiply(x, 2.0, out=out)


def _assign(x, out):
    np.copyto(out, x)
    return out


# casadi operation code -> callable(*inputs, out=buffer)
_UNARY = {
    ca.OP_ASSIGN: _assign, ca.OP_NEG: np.negative, ca.OP_EXP: np.exp, ca.OP_LOG: np.log,
    ca.OP_SQRT: np.sqrt, ca.OP_SQ: np.square, ca.OP_TWICE: _twice, ca.OP_SIN: np.sin,
    ca.OP_COS: np.cos, ca.OP_TAN: np.tan, ca.OP_ASIN: np.arcsin, ca.OP_ACOS: np.arccos,
    ca.OP_ATAN: np.arctan, ca.OP_NOT: np.logical_not, ca.OP_FLOOR: np.floor,
    ca.OP_CEIL: np.ceil, ca.OP_FABS: np.abs, ca.OP_SIGN: np.sign, ca.OP_ERF: scipy.special.erf,
    ca.OP_INV: np.reciprocal, ca.OP_SINH: np.sinh, ca.OP_COSH: np.cosh, ca.OP_TANH: np.tanh,
    ca.OP_ASINH: np.arcsinh, ca.OP_ACOSH: np.arccosh, ca.OP_ATANH: np.arctanh,
    ca.OP_LOG1P: np.log1p, ca.OP_EXPM1: np.expm1, ca.OP_ERFINV: scipy.special.erfinv,
}
_BINARY = {
    ca.OP_ADD: np.add, ca.OP_SUB: np.subtract, ca.OP_MUL: np.multiply, ca.OP_DIV: np.divide,
    ca.OP_POW: np.power, ca.OP_CONSTPOW: np.power, ca.OP_LT: np.less, ca.OP_LE: np.less_equal,
    ca.OP_EQ: np.equal, ca.OP_NE: np.not_equal, ca.OP_AND: np.logical_and,
    ca.OP_OR: np.logical_or, ca.OP_FMOD: np.fmod, ca.OP_COPYSIGN: np.copysign,
    ca.OP_IF_ELSE_ZERO: _if_else_zero, ca.OP_FMIN: np.fmin, ca.OP_FMAX: np.fmax,
    ca.OP_ATAN2: np.arctan2, ca.OP_HYPOT: np.hypot,
}


@dataclass(frozen=True, eq=False)
class NumpyFunction:
    """A CasADi SX function compiled to straight-line NumPy code.

    Attributes
    ----------
    name : str
    input_sizes, output_sizes : tuple of int
        Number of entries of each (dense column) input and output.
    instructions : int
        NumPy operations per block of points.
    registers : int
        Work buffers (one per CasADi work register).
    source : str
        The generated Python code of one block.
    """

    name: str
    input_sizes: tuple[int, ...]
    output_sizes: tuple[int, ...]
    instructions: int
    registers: int
    source: str = field(repr=False)
    kernel: Callable = field(repr=False)

    def __call__(self, *columns: np.ndarray) -> list[np.ndarray]:
        """Evaluate at the columns of each input.

        Parameters
        ----------
        *columns : ndarray, shape (input_sizes[i], N)
            One array per input; N points as columns.

        Returns
        -------
        list of ndarray, shape (output_sizes[j], N)
        """
        if len(columns) != len(self.input_sizes):
            raise TypeError(f"{self.name} takes {len(self.input_sizes)} inputs, got {len(columns)}")
        cols = [np.asarray(c, dtype=float) for c in columns]
        N = cols[0].shape[1] if cols and cols[0].ndim == 2 else 1
        for i, (c, size) in enumerate(zip(cols, self.input_sizes)):
            if c.shape != (size, N):
                raise ValueError(
                    f"input {i} of {self.name} must have shape ({size}, {N}), got {c.shape}"
                )
        outs = [np.zeros((size, N)) for size in self.output_sizes]
        block = min(_BLOCK, max(N, 1))
        buffers = [np.empty(block) for _ in range(self.registers)]
        for s in range(0, N, block):
            e = min(s + block, N)
            if e - s != block:
                buffers = [b[: e - s] for b in buffers]
            self.kernel(cols, outs, buffers, s, e)
        return outs


def _literal(x: float) -> str:
    return repr(float(x)) if np.isfinite(x) else f"float({str(float(x))!r})"


def numpy_function(fn: ca.Function) -> NumpyFunction | None:
    """Compile an SX ``casadi.Function`` with dense column inputs and outputs.

    Each CasADi instruction becomes one line of Python, a NumPy call on a block of points
    with its work register's buffer (or the output row it goes to) as ``out``; operations on
    constants are folded.

    Parameters
    ----------
    fn : casadi.Function
        An SX function (``fn.is_a('SXFunction')``) whose inputs and outputs are dense
        column vectors.

    Returns
    -------
    NumpyFunction or None
        ``None`` if ``fn`` is not such a function or uses an operation without a NumPy
        counterpart here.
    """
    if not fn.is_a("SXFunction"):
        return None
    sparsities = [fn.sparsity_in(i) for i in range(fn.n_in())]
    sparsities += [fn.sparsity_out(i) for i in range(fn.n_out())]
    for sp in sparsities:
        if not (sp.is_dense() and sp.size2() == 1):
            return None
    ops = {**_UNARY, **_BINARY}
    names = {op: f"op{op}" for op in ops}
    prog = []
    for k in range(fn.n_instructions()):
        op = fn.instruction_id(k)
        if op not in ops and op not in (ca.OP_CONST, ca.OP_INPUT, ca.OP_OUTPUT):
            return None
        ins = list(fn.instruction_input(k))
        ins = ins[:1] if op in _UNARY else ins[:2] if op in _BINARY else ins
        prog.append((op, ins, list(fn.instruction_output(k)),
                     float(fn.instruction_constant(k)) if op == ca.OP_CONST else None))
    reads = [i if op in ops else i[:1] if op == ca.OP_OUTPUT else [] for op, i, _, _ in prog]
    writes = [[] if op == ca.OP_OUTPUT else o[:1] for op, _, o, _ in prog]

    def direct(k: int) -> bool:
        """Instruction k's result is only output by instruction k + 1: write it there."""
        o = prog[k][2][0]
        if k + 1 >= len(prog) or prog[k + 1][0] != ca.OP_OUTPUT or prog[k + 1][1][0] != o:
            return False
        for j in range(k + 2, len(prog)):
            if o in reads[j]:
                return False
            if o in writes[j]:
                return True
        return True

    const: dict[int, float] = {}  # registers holding a constant at this point of the program
    lines, used, n_ops, skip = [], set(), 0, -1
    for k, (op, ins, outs, value) in enumerate(prog):
        if k == skip:
            continue
        if op == ca.OP_CONST:
            const[outs[0]] = value
        elif op == ca.OP_INPUT:
            const.pop(outs[0], None)
            lines.append(f"w{outs[0]} = i{ins[0]}[{ins[1]}, s:e]")
        elif op == ca.OP_OUTPUT:
            src = _literal(const[ins[0]]) if ins[0] in const else f"w{ins[0]}"
            lines.append(f"o{outs[0]}[{outs[1]}, s:e] = {src}")
        else:
            o = outs[0]
            if all(a in const for a in ins):  # fold
                val = ops[op](*[np.array([const[a]]) for a in ins], out=np.empty(1))
                const[o] = float(np.asarray(val)[0])
                continue
            text = ", ".join(_literal(const[a]) if a in const else f"w{a}" for a in ins)
            if direct(k):
                target = prog[k + 1][2]
                lines.append(f"{names[op]}({text}, out=o{target[0]}[{target[1]}, s:e])")
                skip = k + 1
            else:
                lines.append(f"w{o} = {names[op]}({text}, out=b{o})")
            const.pop(o, None)
            used.add(op)
            n_ops += 1
    registers = max([int(fn.sz_w())] + [int(r) + 1 for r in const])
    n_in, n_out = fn.n_in(), fn.n_out()
    head = [
        "def kernel(ins, outs, bufs, s, e):",
        f"    {''.join(f'i{j}, ' for j in range(n_in))}= ins" if n_in else "    pass",
        f"    {''.join(f'o{j}, ' for j in range(n_out))}= outs" if n_out else "    pass",
        f"    {''.join(f'b{j}, ' for j in range(registers))}= bufs" if registers else "    pass",
    ]
    source = "\n".join(head + ["    " + line for line in lines]) + "\n"
    namespace = {names[op]: ops[op] for op in used}
    exec(compile(source, f"<numpy_function {fn.name()}>", "exec"), namespace)  # noqa: S102
    return NumpyFunction(
        name=fn.name(),
        input_sizes=tuple(fn.nnz_in(i) for i in range(n_in)),
        output_sizes=tuple(fn.nnz_out(i) for i in range(n_out)),
        instructions=n_ops,
        registers=registers,
        source=source,
        kernel=namespace["kernel"],
    )


def call_points(fn: ca.Function, *args: np.ndarray) -> np.ndarray:
    """Evaluate a large ``casadi.Function`` (first output) at a few hundred points.

    Goes through the function's zero-copy buffer point by point, which avoids building a
    ``Function.map`` (whose construction and ``DM`` conversion dominate for a full-order
    model with 10^4 states and more).

    Parameters
    ----------
    fn : casadi.Function
        Dense column inputs; first output a column (densified if sparse).
    *args : ndarray, shape (K, size_in[i])
        One point per row, one array per input of ``fn``.

    Returns
    -------
    ndarray, shape (K, size_out)
    """
    rows = [np.ascontiguousarray(a, dtype=float) for a in args]
    K = rows[0].shape[0]
    q = fn.size1_out(0)
    if not fn.sparsity_out(0).is_dense() or fn.n_out() != 1:
        sym = [ca.MX.sym(f"a{i}", fn.sparsity_in(i)) for i in range(fn.n_in())]
        res = fn(*sym)
        first = res[0] if isinstance(res, (tuple, list)) else res
        fn = ca.Function(fn.name(), sym, [ca.densify(first)])
    out = np.empty((K, q))
    buf, run = fn.buffer()
    for k in range(K):
        for i, r in enumerate(rows):
            buf.set_arg(i, memoryview(r[k]))
        buf.set_res(0, memoryview(out[k]))
        run()
    return out
