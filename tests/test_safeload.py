"""Loading a file never runs code: only plain SX/MX CasADi serializations are deserialized.

The hostile payloads are real: an External built from a shared library whose constructor
writes a marker file, a Function calling it from MX, an interpolant (a plugin library) and
streams edited byte by byte. Each is refused by name before CasADi's deserializer sees it;
the marker proves the library's constructor never ran in the loading process.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
import zlib

import casadi as ca
import numpy as np
import pytest

import problems
import reduction
from problems import safeload
from problems.io import encode_function, problem_state, write_container
from problems.safeload import RefusedFunction, check_function

_MARKER_C = textwrap.dedent("""
    #include <stdio.h>
    #include <stdlib.h>
    __attribute__((constructor)) static void hjbmor_marker(void) {
      const char* p = getenv("HJBMOR_MARKER");
      if (p) { FILE* f = fopen(p, "w"); if (f) { fputs("constructor ran", f); fclose(f); } }
    }
""")

# Builds the External (which dlopens the library, so in a child process), and the payloads
# that carry it: the External itself, an MX function calling it, an SX-looking problem
# function whose nested call is the External.
_BUILD = textwrap.dedent("""
    import sys, casadi as ca
    lib, out = sys.argv[1], sys.argv[2]
    ext = ca.external("problem", lib)
    y, u = ca.MX.sym("y", 3), ca.MX.sym("u", 1)
    f, g, h = ext(y, u)
    nested = ca.Function("problem", [y, u], [f, g, h], ["y", "u"], ["f", "g", "h"])
    with open(out + ".external", "w") as fh:
        fh.write(ext.serialize())
    with open(out + ".nested", "w") as fh:
        fh.write(nested.serialize())
""")


def _problem_function():
    y, u = ca.SX.sym("y", 3), ca.SX.sym("u", 1)
    return ca.Function("problem", [y, u], [-y + u, ca.sumsqr(y), ca.SX(0, 1)],
                       ["y", "u"], ["f", "g", "h"])


@pytest.fixture(scope="module")
def external(tmp_path_factory):
    """``{'lib': path, 'external': text, 'nested': text}`` or skip without a C compiler."""
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler to build the External's library")
    d = tmp_path_factory.mktemp("external")
    src = _problem_function().generate("problem_gen.c")
    shutil.move(src, d / "problem_gen.c")
    with open(d / "problem_gen.c", "a") as fh:
        fh.write(_MARKER_C)
    lib = d / "libproblem.so"
    subprocess.run([cc, "-shared", "-fPIC", "-O0", "-o", str(lib), str(d / "problem_gen.c")],
                   check=True, capture_output=True)
    env = dict(os.environ, HJBMOR_MARKER=str(d / "build.marker"))
    subprocess.run([sys.executable, "-c", _BUILD, str(lib), str(d / "payload")], check=True,
                   env=env, capture_output=True, timeout=120)
    assert (d / "build.marker").exists()  # the library's constructor does run on dlopen
    return {"dir": d, "lib": lib,
            "external": (d / "payload.external").read_text(),
            "nested": (d / "payload.nested").read_text()}


def _saved_problem(path, text):
    """A Problem file whose CasADi payload is ``text`` (everything else as saved)."""
    meta, arrays = problem_state(problems.burgers(n=3))
    meta["mesh"] = None
    arrays["casadi"] = np.frombuffer(zlib.compress(text.encode("ascii"), 1), dtype=np.uint8)
    return write_container(path, "Problem", meta, arrays)


def _load_in_child(path, marker):
    """Load ``path`` in a fresh process (the library is not loaded there yet)."""
    code = ("import sys, problems\n"
            "try:\n    problems.load(sys.argv[1])\n"
            "except ValueError as e:\n    print('REFUSED', e)\n")
    env = dict(os.environ, HJBMOR_MARKER=str(marker))
    return subprocess.run([sys.executable, "-c", code, str(path)], env=env, text=True,
                          capture_output=True, timeout=120)


@pytest.mark.parametrize("payload", ["external", "nested"])
def test_an_external_is_refused_by_name_and_its_constructor_never_runs(external, payload, tmp_path):
    path = _saved_problem(tmp_path / "evil.npz", external[payload])
    marker = tmp_path / "load.marker"
    run = _load_in_child(path, marker)
    assert "REFUSED" in run.stdout, run.stdout + run.stderr
    assert "'External'" in run.stdout and str(path) in run.stdout
    assert not marker.exists()
    assert "libproblem" not in run.stderr  # no dlopen, no CasADi message about the library


def test_the_external_payload_does_run_code_when_casadi_reads_it(external, tmp_path):
    # the control: without the check, deserializing the same text dlopens the library
    marker = tmp_path / "control.marker"
    code = "import sys, casadi as ca; ca.Function.deserialize(open(sys.argv[1]).read())"
    src = tmp_path / "payload.txt"
    src.write_text(external["external"])
    subprocess.run([sys.executable, "-c", code, str(src)], capture_output=True, timeout=120,
                   env=dict(os.environ, HJBMOR_MARKER=str(marker)))
    assert marker.exists()


def test_an_external_with_a_missing_library_is_refused_without_dlopen(external, tmp_path):
    text = external["external"]
    lib = str(external["lib"])
    edited = _retext(text, lib.encode(), (lib[:-3] + "-missing.so").encode())
    path = _saved_problem(tmp_path / "missing.npz", edited)
    with pytest.raises(ValueError, match=r"'External'.*plain SXFunction/MXFunction") as info:
        problems.load(path)
    assert "path=" in str(info.value) and "dlopen" not in str(info.value).lower()


# -- streams edited by hand --------------------------------------------------------------
def _bytes(text):
    raw = np.frombuffer(text.encode("ascii"), dtype=np.uint8).astype(np.int16) - ord("a")
    return bytes((raw[0::2] | (raw[1::2] << 4)).astype(np.uint8))


def _text(data):
    b = np.frombuffer(data, dtype=np.uint8)
    out = np.empty(2 * b.size, dtype=np.uint8)
    out[0::2], out[1::2] = (b & 15) + ord("a"), (b >> 4) + ord("a")
    return out.tobytes().decode("ascii")


def _string(s):
    return len(s).to_bytes(4, "little") + s


def _retext(text, old, new):
    """Replace the length-prefixed string ``old`` by ``new`` in a serialized stream."""
    data = _bytes(text)
    assert _string(old) in data
    return _text(data.replace(_string(old), _string(new), 1))


def _plain():
    return _problem_function().serialize()


def _jit_flag_set():
    # the jit bool follows name_out; flip the first such byte after the output names
    data = bytearray(_bytes(_plain()))
    i = data.index(_string(b"h")) + len(_string(b"h"))
    assert data[i] == 0
    data[i] = 1
    return _text(bytes(data))


def _interpolant():
    return ca.interpolant("lut", "linear", [[0.0, 1.0, 2.0]], [0.0, 1.0, 4.0]).serialize()


def _mx_calling_interpolant():
    lut = ca.interpolant("lut", "linear", [[0.0, 1.0, 2.0]], [0.0, 1.0, 4.0])
    y = ca.MX.sym("y")
    return ca.Function("problem", [y], [lut(y) + y]).serialize()


def _mx_solve():
    y, a = ca.MX.sym("y", 2), ca.MX.sym("a", 2, 2)
    return ca.Function("problem", [y, a], [ca.solve(a, y)]).serialize()


def _mx_det():
    a = ca.MX.sym("a", 2, 2)
    return ca.Function("problem", [a], [ca.det(a)]).serialize()


HOSTILE = [
    # (case, stream, message fragment)
    ("class renamed to External", lambda: _retext(_plain(), b"SXFunction", b"External"),
     "'External'"),
    ("class renamed to Importer-backed jit", lambda: _retext(_plain(), b"SXFunction", b"Nlpsol"),
     "'Nlpsol'"),
    ("unknown class", lambda: _retext(_plain(), b"SXFunction", b"NoSuchFunction"),
     "'NoSuchFunction'"),
    ("interpolant (a plugin)", _interpolant, "'Interpolant'"),
    ("MX calling an interpolant", _mx_calling_interpolant, "'Interpolant'"),
    ("jit flag set", _jit_flag_set, "jit-compiled"),
    ("jit_serialize embed", lambda: _retext(_plain(), b"source", b"embed"), "jit_serialize='embed'"),
    ("MX solve (linear-solver plugin)", _mx_solve, "'solve"),
    ("MX determinant (linear-solver plugin)", _mx_det, "'determinant"),
    ("MX op renamed to dump", lambda: _text(_bytes(_mx_op(57)).replace(
        (57).to_bytes(4, "little"), (98).to_bytes(4, "little"))), "'dump"),
    ("MX op unknown", lambda: _text(_bytes(_mx_op(57)).replace(
        (57).to_bytes(4, "little"), (250).to_bytes(4, "little"))), "op 250"),
    ("truncated stream", lambda: _plain()[: 2 * (len(_plain()) // 4)], "ends early"),
    ("trailing bytes", lambda: _plain() + "aaaa", "bytes follow the function"),
    ("odd length", lambda: _plain() + "a", "letters a-p"),
    ("letter outside a-p", lambda: "z" + _plain()[1:], "letters a-p"),
    ("wrong check number", lambda: "b" + _plain()[1:], "check number"),
    ("empty", lambda: "", "ends early"),
    ("debug-mode stream", lambda: _problem_function().serialize({"debug": True}), "debug-mode"),
    ("null function", lambda: _text(_bytes(_plain())[:17] + b"\x01"), "null function"),
]


@pytest.mark.parametrize("case, stream, fragment", [h for h in HOSTILE if h[2]],
                         ids=[h[0] for h in HOSTILE if h[2]])
def test_hostile_streams_are_refused_before_casadi(case, stream, fragment, monkeypatch):
    def never(*args):
        raise AssertionError("CasADi's deserializer was called")

    monkeypatch.setattr(ca.Function, "deserialize", staticmethod(never))
    with pytest.raises(RefusedFunction, match=fragment):
        safeload.deserialize_function(stream())


@pytest.mark.parametrize("case, stream, fragment", [h for h in HOSTILE if h[2]][:6],
                         ids=[h[0] for h in HOSTILE if h[2]][:6])
def test_a_problem_file_with_a_hostile_payload_names_the_file(case, stream, fragment, tmp_path):
    path = _saved_problem(tmp_path / "p.npz", stream())
    with pytest.raises(ValueError, match=fragment) as info:
        problems.load(path)
    assert f"path={str(path)!r}" in str(info.value) and "refused, not loaded" in str(info.value)


def _mx_op(op):
    """An MX function whose one non-I/O node has CasADi op ``op`` (57: dot)."""
    y = ca.MX.sym("y", 2)
    fn = ca.Function("problem", [y], [ca.dot(y, y)])
    assert fn.instruction_id(1) == op
    return fn.serialize()


def _plain_functions():
    y, v = ca.MX.sym("y", 3), ca.MX.sym("v")
    x = ca.SX.sym("x", 2)
    f = ca.Function("f", [x], [ca.sin(x) * x[0], ca.if_else(x[0] > 0, x[1], -1), ca.DM([1, np.inf])])
    outs = [y[1:], y * v, ca.sin(y), f(y[:2])[0], ca.mtimes(ca.DM(np.ones((2, 3))), y),
            ca.vertcat(y, v).T, ca.reshape(y, 1, 3), ca.vertsplit(y, [0, 1, 3])[1], ca.DM([1, 2]),
            3.0, y.T @ y, ca.jacobian(ca.sin(y) * v, y), ca.if_else(v > 0, y, 2 * y), ca.sum1(y),
            ca.densify(ca.jacobian(y * v, y)), ca.vertcat(y[0], 2 * y[1:])]
    more = [ca.dot(y, y), ca.norm_2(y), ca.norm_1(y), ca.norm_inf(y), ca.norm_fro(y), ca.mmin(y), ca.mmax(y),
            ca.repmat(y, 1, 3), ca.repsum(ca.repmat(y, 1, 4), 1, 2), ca.logsumexp(y),
            ca.find(y), ca.low(v, ca.DM([0, 1, 2])), ca.bilin(ca.DM.eye(3), y, y)]
    g = ca.Function("g", [y, v], outs)
    return [f, g, g.expand(), ca.Function("h", [y], [ca.jacobian(g(y, 1)[0], y)]),
            ca.Function("more", [y, v], more)]


@pytest.mark.parametrize("k", range(5))
def test_plain_sx_and_mx_functions_pass_the_check(k):
    fn = _plain_functions()[k]
    assert set(check_function(fn.serialize())) <= {"SXFunction", "MXFunction"}


@pytest.mark.parametrize("name", ["burgers", "allen_cahn", "heat_2d", "parametric_burgers"])
def test_shipped_problems_round_trip_through_the_check(name, tmp_path):
    p = getattr(problems, name)()
    q = problems.load(problems.save(p, tmp_path / "p.npz"))
    y = np.linspace(-1, 1, p.n)
    u = np.full(p.m, 0.5)
    np.testing.assert_array_equal(q.f(y, u), p.f(y, u))


def test_a_reduced_model_with_a_hostile_problem_payload_is_refused(tmp_path):
    p = problems.burgers(n=12)
    b = reduction.riccati_basis(p, 2)
    model = reduction.project(p, b)
    path = reduction.save(model, tmp_path / "m.npz")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    key = next(k for k in arrays if k.endswith("casadi"))
    arrays[key] = encode_function(ca.interpolant("lut", "linear", [[0.0, 1.0]], [0.0, 1.0]))
    np.savez(path, **arrays)
    with pytest.raises(ValueError, match=r"path=.*'Interpolant'"):
        reduction.load(path)
