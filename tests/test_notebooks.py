"""The notebooks (jupytext percent format) run top to bottom on small settings (slow)."""
import pathlib
import runpy

import jupytext
import numpy as np
import pytest

import problems
from workbench.registry import PROBLEMS

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.py"))


def test_the_notebooks_are_jupytext_percent_files():
    assert [p.name for p in NOTEBOOKS] == ["01_quickstart.py", "02_linear_example.py", "03_burgers.py",
                                           "04_study.py", "05_fem.py"]
    for path in NOTEBOOKS:
        nb = jupytext.read(path)
        assert nb.metadata["jupytext"]["text_representation"]["format_name"] == "percent"
        kinds = [c.cell_type for c in nb.cells]
        assert kinds[0] == "markdown" and kinds.count("code") >= 3, path.name


@pytest.fixture
def run(tmp_path, monkeypatch):
    """Run a notebook as a script in quick mode; returns its namespace."""
    monkeypatch.setenv("WORKBENCH_NOTEBOOK_QUICK", "1")
    monkeypatch.chdir(tmp_path)
    return lambda name: runpy.run_path(str(ROOT / "notebooks" / name), run_name="notebook")


@pytest.mark.slow
def test_quickstart_controls_a_problem_it_defines(run):
    ns = run("01_quickstart.py")
    p = ns["p"]
    assert isinstance(p, problems.Problem) and p.name not in PROBLEMS
    assert not ns["result"].bugs and ns["opt"].success
    assert {"HJB Ricc", "HJB PODadj"} <= set(ns["feedbacks"])


@pytest.mark.slow
def test_linear_example_notebook(run):
    ns = run("02_linear_example.py")
    assert all(r.cached for r in ns["again"].results)
    assert len(ns["paths"]) == 5


@pytest.mark.slow
def test_burgers_notebook(run):
    ns = run("03_burgers.py")
    assert not ns["check"].bugs and len(ns["paths"]) == 2


@pytest.mark.slow
def test_study_notebook_studies_a_problem_that_is_not_shipped(run):
    ns = run("04_study.py")
    res = ns["result"]
    assert res.name == ns["p"].name and res.name not in PROBLEMS
    assert list(ns["doc"]["rows"]["Ricc"]) == ["hump", "front"]
    assert not res.gaps.bugs and len(ns["findings"](res)) >= 5


@pytest.mark.slow
def test_fem_notebook_controls_the_finite_element_model(run):
    ns = run("05_fem.py")
    p, basis = ns["p"], ns["basis"]
    assert p.mass is not None and p.n == ns["room"].n
    np.testing.assert_allclose(basis.W_rhs.T @ (p.mass @ basis.V), np.eye(basis.rank), atol=1e-10)
    assert ns["sol"].converged and ns["closed"].cost < ns["uncontrolled"].cost
    assert ns["outside"] <= 0.1
    for name in ("fem_domain.png", "fem_state.png", "fem_control.png"):
        assert pathlib.Path(name).stat().st_size > 1000
    walled = ns["walled"]  # the Robin room with a controlled window, the wall x = -1 of length 2
    assert walled.boundary_control("window").sum() == pytest.approx(2.0, rel=1e-12)
    assert ns["window_basis"].info["lqr"].residual <= 1e-8
