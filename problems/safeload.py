"""The one door through which stored CasADi functions are deserialized.

CasADi's deserializer builds whatever a stream names: an ``External`` (``dlopen`` of a shared
library), a jit-compiled function (an ``Importer``, and with ``jit_serialize='embed'`` a
library written to disk and loaded), solver and linear-solver plugins, a ``ConstantFile``
that reads a file. :func:`deserialize_function` first reads the whole stream in Python,
without CasADi, and accepts it only if it is a plain ``SXFunction`` or ``MXFunction`` whose
nested functions are plain as well, built from node kinds of a fixed list (arithmetic,
symbols, constants, calls, concatenation, slicing, products); anything else, or a stream
that does not parse to its last byte, raises :class:`RefusedFunction` naming what was found,
and CasADi never sees it.

The layout read here is CasADi's serialization protocol 3 (``serializing_stream.cpp``,
``function_internal.cpp``, ``sx_function.cpp``, ``mx_function.cpp`` and the node classes),
non-debug streams, as written by ``casadi.Function.serialize()``.
"""

from __future__ import annotations

import struct

import numpy as np

__all__ = ["RefusedFunction", "check_function", "deserialize_function"]

_CHECK = 123456789012345
_PROTOCOL = 3
_BASES = ("SXFunction", "MXFunction")
_FD_METHODS = ("", "forward", "backward", "central", "smoothing")  # built-in finite differences
_MAX_NESTING = 64
_BLAS = ("", "reference")  # built in; any other BLAS name is a plugin

# casadi/core/calculus.hpp: CASADI_MATH_BINARY_BUILTIN (+ OP_IF_ELSE_ZERO) and
# CASADI_MATH_UNARY_BUILTIN, by their numbers in CasADi's Operation enum (OP_PRINTME left out).
_BINARY = {1: "add", 2: "sub", 3: "mul", 4: "div", 8: "pow", 9: "constpow", 19: "lt",
           20: "le", 21: "eq", 22: "ne", 24: "and", 25: "or", 28: "fmod", 31: "copysign",
           32: "if_else_zero", 34: "fmin", 35: "fmax", 43: "atan2", 88: "lift", 95: "hypot",
           97: "remainder"}
_UNARY = {0: "assign", 5: "neg", 6: "exp", 7: "log", 10: "sqrt", 11: "sq", 12: "twice",
          13: "sin", 14: "cos", 15: "tan", 16: "asin", 17: "acos", 18: "atan", 23: "not",
          26: "floor", 27: "ceil", 29: "fabs", 30: "sign", 33: "erf", 36: "inv", 37: "sinh",
          38: "cosh", 39: "tanh", 40: "asinh", 41: "acosh", 42: "atanh", 86: "erfinv",
          93: "log1p", 94: "expm1"}
_OP_CONST, _OP_INPUT, _OP_OUTPUT, _OP_PARAMETER, _OP_CALL = 44, 45, 46, 47, 48
# MX node kinds read here (any other op is refused by its name)
_MX_NODES = {_OP_CONST: "constant", _OP_INPUT: "input", _OP_OUTPUT: "output",
             _OP_PARAMETER: "symbol", _OP_CALL: "call", 52: "mtimes", 54: "transpose",
             60: "horzcat", 61: "vertcat", 62: "diagcat", 63: "horzsplit", 64: "vertsplit",
             65: "diagsplit", 66: "reshape", 69: "getnonzeros", 71: "addnonzeros",
             73: "setnonzeros", 75: "project", 92: "sparsity_cast", -1: "output of a call",
             49: "find", 50: "low", 56: "inverse", 57: "dot", 58: "bilin", 59: "rank1",
             78: "norm2", 79: "norm1", 80: "norminf", 81: "normf", 82: "mmin", 83: "mmax",
             84: "horzrepmat", 85: "horzrepsum", 96: "logsumexp"}
# names of the ops refused, for the message (casadi.OP_*)
_OP_NAMES = {49: "find", 50: "low", 51: "map", 53: "solve (a linear-solver plugin)",
             55: "determinant (a linear-solver plugin)", 67: "subref", 68: "subassign",
             70: "getnonzeros_param", 72: "addnonzeros_param", 74: "setnonzeros_param",
             76: "assertion", 77: "monitor", 87: "printme", 89: "einstein", 90: "bspline",
             91: "convexify", 98: "dump (writes files)", 99: "kron", 100: "kron_contract"}


class RefusedFunction(ValueError):
    """A stored CasADi function that is not a plain SX/MX function (or does not parse)."""


class _Reader:
    """CasADi's non-debug stream: each byte as two letters 'a' + nibble (low nibble first)."""

    def __init__(self, text: str):
        raw = np.frombuffer(text.encode("latin-1"), dtype=np.uint8).astype(np.int16) - ord("a")
        if raw.size % 2 or (raw.size and (raw.min() < 0 or raw.max() > 15)):
            raise RefusedFunction("the stream is not CasADi's serialization (letters a-p, in pairs)")
        self.data = (raw[0::2] | (raw[1::2] << 4)).astype(np.uint8).tobytes()
        self.pos = 0
        self.nodes: list[str] = []  # kind of each shared object, in CasADi's numbering
        self.bases: list[str] = []

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise RefusedFunction(f"the stream ends early (at byte {self.pos} of {len(self.data)})")
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def char(self) -> int:
        return self.take(1)[0]

    def boolean(self) -> bool:
        c = self.char()
        if c not in (0, 1):
            raise RefusedFunction(f"a boolean of value {c} at byte {self.pos - 1}")
        return bool(c)

    def i32(self) -> int:
        return struct.unpack("<i", self.take(4))[0]

    def i64(self) -> int:
        return struct.unpack("<q", self.take(8))[0]

    def u64(self) -> int:
        return struct.unpack("<Q", self.take(8))[0]

    def double(self) -> float:
        return struct.unpack("<d", self.take(8))[0]

    def count(self, size: int) -> int:
        n = self.i64()
        if n < 0 or n * size > len(self.data) - self.pos:
            raise RefusedFunction(f"a vector of {n} entries at byte {self.pos - 8} does not fit in "
                                  f"the {len(self.data) - self.pos} bytes left")
        return n

    def string(self) -> str:
        n = self.i32()
        if n < 0:
            raise RefusedFunction(f"a string of length {n} at byte {self.pos - 4}")
        return self.take(n).decode("latin-1")

    def vector(self, item, size: int = 1) -> list:
        return [item() for _ in range(self.count(size))]

    def version(self, cls: str, lo: int, hi: int) -> int:
        v = self.i32()
        if not lo <= v <= hi:
            raise RefusedFunction(f"{cls} serialization version {v} is not one this check reads "
                                  f"({lo}..{hi})")
        return v

    # -- shared objects: flag 'd' (definition, numbered when complete) or 'r' (reference)
    # A null object (an empty Function or Sparsity) is numbered "null": CasADi's writer keys
    # shared objects by pointer, so every later null object of any kind refers to the first.
    def shared(self, kind: str, define) -> None:
        flag = self.char()
        if flag == ord("r"):
            k = self.i64()
            if not 0 <= k < len(self.nodes) or self.nodes[k] not in (kind, "null"):
                raise RefusedFunction(f"a reference to shared object {k} that is not a {kind}")
        elif flag == ord("d"):
            null = define()
            self.nodes.append("null" if null else kind)
        else:
            raise RefusedFunction(f"a shared-object flag {flag!r} at byte {self.pos - 1}")

    def sparsity(self) -> None:
        self.shared("Sparsity", lambda: not self.vector(self.i64, 8))

    def empty_dict(self, what: str) -> None:
        n = self.count(1)
        if n:
            raise RefusedFunction(f"the function's {what} hold {n} entries (only empty option "
                                  "dictionaries are read)")

    # -- functions
    def function(self, depth: int) -> bool:
        """``Function::deserialize``: null flag, class name, body."""
        if depth > _MAX_NESTING:
            raise RefusedFunction(f"functions nested deeper than {_MAX_NESTING}")
        if self.boolean():
            return True  # a null Function
        base = self.string()
        if base not in _BASES:
            raise RefusedFunction(
                f"it holds a CasADi {base!r} function; only plain SXFunction/MXFunction "
                "serializations load (External, jit, plugin and solver functions would load code)")
        self.bases.append(base)
        outer = getattr(self, "depth", 0)
        self.function_internal(depth)
        self.version("XFunction", 1, 1)
        if base == "SXFunction":
            self.vector(self.sx_matrix)          # XFunction::in
            self.sx_body(depth)
            self.vector(self.sx_matrix)          # XFunction::out
        else:
            self.vector(self.mx)
            self.mx_body(depth)
            self.vector(self.mx)
        self.depth = outer
        return False

    def nested(self, depth: int) -> None:
        self.shared("Function", lambda: self.function(depth + 1))

    def function_internal(self, depth: int) -> None:
        v = self.version("ProtoFunction", 1, 2)
        self.string()                                    # name
        for _ in range(3 + 2 * (v >= 2)):                # verbose, print_time, record_time, ...
            self.boolean()
        v = self.version("FunctionInternal", 1, 9)
        self.vector(self.boolean)                        # is_diff_in
        self.vector(self.boolean)                        # is_diff_out
        self.vector(self.sparsity)                       # sp_in
        self.vector(self.sparsity)                       # sp_out
        self.vector(self.string, 4)                      # name_in
        self.vector(self.string, 4)                      # name_out
        if self.boolean():
            raise RefusedFunction("it holds a jit-compiled function (jit=True would compile and "
                                  "load a library)")
        self.boolean()                                   # jit_cleanup
        if v >= 2:
            mode = self.string()
            if mode != "source":
                raise RefusedFunction(f"it holds a function with jit_serialize={mode!r} (a "
                                      "library written or loaded at load time)")
        self.boolean()                                   # jit_temp_suffix
        self.string()                                    # jit_base_name
        self.empty_dict("jit_options")
        if v >= 9:
            self.empty_dict("codegen_options")
        self.string()                                    # compiler_plugin (unused without jit)
        self.boolean()                                   # has_refcount
        if v >= 6:
            self.empty_dict("cache_init")
        self.nested(depth)                               # derivative_of
        self.double()                                    # jac_penalty
        for _ in range(8):                               # enable_forward ... enable_fd_op
            self.boolean()
        self.double(), self.double()                     # ad_weight, ad_weight_sp
        self.boolean(), self.boolean()                   # always_inline, never_inline
        self.i64()                                       # max_num_dir
        if v < 3:
            self.boolean()                               # regularity_check
        self.boolean()                                   # inputs_check
        self.double()                                    # fd_step
        fd = self.string()
        if fd not in _FD_METHODS:
            raise RefusedFunction(f"it holds a function with fd_method={fd!r} (a plugin); "
                                  f"the built-in ones are {list(_FD_METHODS)}")
        self.boolean(), self.boolean()                   # print_in, print_out
        if v >= 7:
            self.boolean()                               # print_canonical
        if v >= 4:
            self.i64()                                   # max_io
        if self.boolean() | self.boolean():              # dump_in, dump_out
            raise RefusedFunction("it holds a function that dumps its inputs or outputs to files")
        self.string(), self.string()                     # dump_dir, dump_format
        self.empty_dict("forward_options")
        self.empty_dict("reverse_options")
        if v >= 5:
            self.empty_dict("jacobian_options")
            self.empty_dict("der_options")
        self.nested(depth)                               # custom_jacobian
        if v >= 8:
            self.vector(lambda: self.nested(depth))      # registered_functions
        for _ in range(8):                               # sz_arg_per ... sz_w_tmp
            self.u64()

    # -- SX
    def sx_matrix(self) -> None:
        self.sparsity()
        self.vector(self.sx_elem)

    def sx_elem(self) -> None:
        """One ``SXElem`` (iterative: expression graphs are deeper than Python's stack)."""
        stack: list[list] = []

        def start() -> None:
            flag = self.char()
            if flag == ord("r"):
                k = self.i64()
                if not 0 <= k < len(self.nodes) or self.nodes[k] != "SXElem":
                    raise RefusedFunction(f"a reference to shared object {k} that is not an SX node")
                return
            if flag != ord("d"):
                raise RefusedFunction(f"a shared-object flag {flag!r} at byte {self.pos - 1}")
            op = self.i64()
            if op in _BINARY:
                stack.append([2, None])
            elif op in _UNARY:
                stack.append([1, None])
            elif op == _OP_PARAMETER:
                self.string()
                self.nodes.append("SXElem")
            elif op == _OP_CONST:
                t = chr(self.char())
                if t == "r":
                    self.double()
                elif t == "i":
                    self.i32()
                elif t not in "01nfFm":
                    raise RefusedFunction(f"an SX constant of unknown type {t!r}")
                self.nodes.append("SXElem")
            elif op == _OP_CALL:
                self.nested(self.depth)
                stack.append([self.count(1), None])
            elif op == -1:
                stack.append([1, self.i32])
            else:
                raise RefusedFunction(f"an SX node of unknown op {op} "
                                      f"({_OP_NAMES.get(op, 'not an SX operation')})")

        start()
        while stack:
            frame = stack[-1]
            if frame[0]:
                frame[0] -= 1
                start()
            else:
                if frame[1] is not None:
                    frame[1]()
                stack.pop()
                self.nodes.append("SXElem")

    def sx_body(self, depth: int) -> None:
        self.depth = depth
        v = self.version("SXFunction", 1, 4)
        n_instr = self.u64()
        self.u64()                                       # worksize
        for _ in range(3):                               # free_vars, operations, constants
            self.vector(self.sx_elem)
        self.vector(self.double, 8)                      # default_in
        if v >= 2:
            for _ in range(6):
                self.u64()
            n_el = self.u64()
            for _ in range(n_el):
                self.nested(depth)
                for _ in range(4):
                    self.vector(self.i32, 4)
            self.vector(self.boolean)                    # copy_elision
        if n_instr * 16 > len(self.data) - self.pos:
            raise RefusedFunction(f"{n_instr} SX instructions do not fit in the stream")
        self.take(16 * n_instr)                          # op, i0, i1, i2 (int32 each)
        self.boolean()                                   # live_variables
        if v >= 3:
            self.boolean()                               # print_instructions
        if v >= 4:
            self.dump_trace()

    # -- MX
    def mx(self) -> None:
        """One ``MX`` (iterative, as :meth:`sx_elem`)."""
        stack: list[list] = []

        def start() -> None:
            flag = self.char()
            if flag == ord("r"):
                k = self.i64()
                if not 0 <= k < len(self.nodes) or self.nodes[k] != "MX":
                    raise RefusedFunction(f"a reference to shared object {k} that is not an MX node")
                return
            if flag != ord("d"):
                raise RefusedFunction(f"a shared-object flag {flag!r} at byte {self.pos - 1}")
            op = self.i32()
            tail = []
            if op in _BINARY:
                if self.char() > 3:
                    raise RefusedFunction("an MX binary node with unknown scalar flags")
                tail = [self.i32]
            elif op in _UNARY:
                tail = [self.i32]
            elif op not in _MX_NODES:
                raise RefusedFunction(f"an MX node of kind {_OP_NAMES.get(op, op)!r} "
                                      f"(op {op}), not in the list of plain node kinds read here")
            elif op == _OP_CONST:
                t = chr(self.char())
                if t == "a":
                    tail = [lambda: self.vector(self.double, 8)]
                elif t == "D":
                    self.double()
                elif t == "I":
                    self.i64()
                elif t not in "z01m":
                    raise RefusedFunction(f"an MX constant of type {t!r} (ConstantFile 'f' reads a "
                                          "file, pool 'p'); only in-stream constants are read")
                if t == "z":  # ZeroByZero: no body
                    self.nodes.append("MX")
                    return
            elif op in (_OP_INPUT, _OP_OUTPUT):
                tail = [self.i64, self.i64, self.i64]
            elif op == _OP_PARAMETER:
                tail = [self.string]
            elif op == _OP_CALL:
                tail = [lambda: self.nested(self.depth)]
            elif op == 52:
                self.multiplication_kind(tail)
            elif op == 54:
                self.boolean()
            elif op in (63, 64, 65):
                tail = [lambda: self.vector(self.i64, 8), lambda: self.vector(self.sparsity)]
            elif op in (69, 71, 73):
                t = chr(self.char())
                if t == "a":
                    tail = [lambda: self.vector(self.i64, 8)]
                elif t == "b":
                    tail = [self.slice]
                elif t == "c":
                    tail = [self.slice, self.slice]
                else:
                    raise RefusedFunction(f"a nonzero-access node of unknown type {t!r}")
            elif op == 75:
                if chr(self.char()) not in "nds":
                    raise RefusedFunction("a projection node of unknown type")
            elif op in (-1, 50, 84, 85):  # output index, lookup mode, repetitions
                tail = [self.i64]
            stack.append([self.count(1), [self.sparsity, *tail]])

        start()
        while stack:
            frame = stack[-1]
            if frame[0]:
                frame[0] -= 1
                start()
            else:
                for read in frame[1]:
                    read()
                stack.pop()
                self.nodes.append("MX")

    def slice(self) -> None:
        self.i64(), self.i64(), self.i64()

    def multiplication_kind(self, tail: list) -> None:
        # before CasADi 3.8 a bool (dense or not, no body field); since, a kind name and a
        # BLAS name in the body
        first = self.data[self.pos] if self.pos < len(self.data) else -1
        if first in (0, 1):
            self.boolean()
            return
        kind = self.string()
        if kind not in ("base", "dense", "dense_sparse", "pseudo_dense"):
            raise RefusedFunction(f"a matrix product of kind {kind!r}")

        def blas() -> None:
            name = self.string()
            if name not in _BLAS:
                raise RefusedFunction(f"a matrix product with BLAS {name!r} (a plugin)")
        tail.append(blas)
        if kind == "pseudo_dense":
            tail.extend([self.sparsity, self.sparsity, self.sparsity])

    def mx_body(self, depth: int) -> None:
        self.depth = depth
        v = self.version("MXFunction", 1, 3)
        n_instr = self.u64()
        if n_instr > len(self.data) - self.pos:
            raise RefusedFunction(f"{n_instr} MX instructions do not fit in the stream")
        for _ in range(n_instr):
            self.mx()                                    # alg::data
            self.vector(self.i64, 8)                     # alg::arg
            self.vector(self.i64, 8)                     # alg::res
        self.vector(self.i64, 8)                         # workloc
        self.vector(self.mx)                             # free_vars
        self.vector(self.double, 8)                      # default_in
        self.boolean()                                   # live_variables
        if v >= 2:
            self.boolean()                               # print_instructions
        if v >= 3:
            self.dump_trace()

    def dump_trace(self) -> None:
        if self.boolean():
            raise RefusedFunction("it holds a function with dump_trace=True (writes files)")


def check_function(text: str) -> list[str]:
    """Read a ``casadi.Function.serialize()`` stream without CasADi; the classes it holds.

    Raises
    ------
    RefusedFunction
        The stream holds anything but plain SX/MX functions, or does not parse to its end.
    """
    if not isinstance(text, str):
        raise RefusedFunction(f"the stored function is a {type(text).__name__}, not a string")
    r = _Reader(text)
    if r.i64() != _CHECK:
        raise RefusedFunction("the stream does not start with CasADi's serialization check number")
    v = r.i64()
    if v != _PROTOCOL:
        raise RefusedFunction(f"CasADi serialization protocol {v}; this check reads {_PROTOCOL}")
    if r.boolean():
        raise RefusedFunction("a debug-mode stream (this check reads the plain format written by "
                              "casadi.Function.serialize())")
    r.depth = 0
    r.function(0)
    if not r.bases:
        raise RefusedFunction("the stream holds a null function")
    if r.pos != len(r.data):
        raise RefusedFunction(f"{len(r.data) - r.pos} bytes follow the function (of "
                              f"{len(r.data)}); the stream is not one plain function")
    return r.bases


def deserialize_function(text: str):
    """``casadi.Function.deserialize(text)`` after :func:`check_function` accepted it."""
    check_function(text)
    import casadi as ca

    return ca.Function.deserialize(text)
