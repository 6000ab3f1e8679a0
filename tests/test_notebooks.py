"""The notebooks (jupytext percent format) run top to bottom on small settings."""
import os
import pathlib
import subprocess
import sys

import jupytext
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.py"))


def test_there_are_three_notebooks():
    assert [p.name for p in NOTEBOOKS] == ["01_quickstart.py", "02_linear_example.py", "03_burgers.py"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path, tmp_path):
    nb = jupytext.read(path)
    assert nb.metadata["jupytext"]["text_representation"]["format_name"] == "percent"
    kinds = [c.cell_type for c in nb.cells]
    assert kinds[0] == "markdown" and kinds.count("code") >= 3
    env = dict(os.environ, WORKBENCH_NOTEBOOK_QUICK="1", MPLBACKEND="Agg",
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, str(path)], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr


def test_quickstart_defines_a_new_problem():
    text = (ROOT / "notebooks" / "01_quickstart.py").read_text()
    assert "problems.Problem(" in text
    for shipped in ("problems.burgers(", "problems.advection_diffusion(", "problems.allen_cahn(", "problems.heat_2d("):
        assert shipped not in text
    for step in ("reduction.", "hjb.solve(", "HJBFeedback(", "validate_feedbacks("):
        assert step in text
