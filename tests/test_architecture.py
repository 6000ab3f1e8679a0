"""The shape of the code: packages meet at their doors, and functions stay small.

Each package's ``__init__`` exports what the other packages use; a package that reaches into
another's modules (``from hjb.affine import split``, ``problems.integrators.FastCall``)
couples to its inside. The one exception is ``problems.container``, the NumPy-only serializer
at the bottom of the chain, which every package imports (``hjb`` cannot import the rest of
``problems``: it would load CasADi).
"""
import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("problems", "reduction", "hjb", "workbench")
#: Modules of one package that the others may import by path.
SHARED = {"problems.container"}
#: Most parameters a function may take (dataclass constructors are generated, not counted).
MAX_PARAMETERS = 12


def _submodules(package: str) -> set[str]:
    d = ROOT / package
    return ({f.stem for f in d.glob("*.py") if f.stem != "__init__"}
            | {s.name for s in d.iterdir() if (s / "__init__.py").is_file()})


def _sources():
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            yield package, path, ast.parse(path.read_text(), filename=str(path))


def _leaks(package: str, where: str, tree: ast.AST) -> list[str]:
    """Imports of, and attribute paths into, another package's modules (not its door)."""
    subs = {p: _submodules(p) for p in PACKAGES}
    out = []
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        for name in names:
            top = name.split(".")[0]
            if top in PACKAGES and top != package and name != top and name not in SHARED:
                out.append(f"{where}:{node.lineno} imports {name}")
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and node.value.id in PACKAGES and node.value.id != package
                and node.attr in subs[node.value.id] and f"{node.value.id}.{node.attr}" not in SHARED):
            out.append(f"{where}:{node.lineno} uses {node.value.id}.{node.attr}")
    return out


def test_packages_use_each_others_doors():
    leaks = [leak for package, path, tree in _sources()
             for leak in _leaks(package, str(path.relative_to(ROOT)), tree)]
    assert not leaks, "import the other package's public names instead:\n" + "\n".join(leaks)


def test_the_doors_check_finds_a_leak():
    code = ("from hjb.affine import split\nimport problems.io\nimport problems\nx = problems.fd.Mesh1D\n"
            "from problems.container import check_choice\nfrom hjb import solve\n")
    assert _leaks("workbench", "f.py", ast.parse(code)) == [
        "f.py:1 imports hjb.affine", "f.py:2 imports problems.io", "f.py:4 uses problems.fd"]
    assert _leaks("hjb", "f.py", ast.parse("from hjb.affine import split\n")) == []  # its own modules


def _parameters(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    a = fn.args
    names = [x.arg for x in a.posonlyargs + a.args + a.kwonlyargs]
    count = len(names) + (a.vararg is not None) + (a.kwarg is not None)
    return count - (1 if names and names[0] in ("self", "cls") else 0)


def test_no_function_takes_more_than_twelve_parameters():
    big = [f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({_parameters(node)})"
           for _, path, tree in _sources() for node in ast.walk(tree)
           if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
           and _parameters(node) > MAX_PARAMETERS]
    assert not big, "group the options into a settings object:\n" + "\n".join(big)
