"""The README's set-up commands and quick start stay true."""
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
TEST_COMMAND = 'pip install -e ".[test]" && python -m pytest'


def test_readme_and_ci_run_the_same_test_command():
    block = re.search(r"```bash\n(.*?)```", README, re.S).group(1).strip().splitlines()
    assert len(block) == 2
    assert block[0].split("#")[0].strip() == "pip install -e . && python -m workbench paper"
    assert block[1].split("#")[0].strip() == TEST_COMMAND
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert TEST_COMMAND in ci  # the default run, then the slow tests
    assert ci.index(TEST_COMMAND) < ci.index("python -m pytest -m slow")


@pytest.mark.slow
def test_quick_start_and_feedback_example_run():
    code = re.search(r"## Quick start.*?```python\n(.*?)```", README, re.S).group(1)
    assert len(code.strip().splitlines()) <= 30
    namespace: dict = {}
    exec(compile(code, "README quick start", "exec"), namespace)
    more = re.search(r"## From problem to feedback.*?```python\n(.*?)```", README, re.S).group(1)
    exec(compile(more, "README feedback example", "exec"), namespace)
    # the HJB feedback is no better than the open-loop optimum on the same intervals, and close
    assert namespace["best"].success
    assert namespace["best"].cost <= namespace["closed"].cost * (1 + 1e-3)
    assert namespace["closed"].cost <= 1.1 * namespace["best"].cost
    study = re.search(r"## A study of your problem.*?```python\n(.*?)```", README, re.S).group(1)
    exec(compile(study, "README study", "exec"), namespace)
    doc = namespace["result"].to_json()
    assert list(doc["rows"]["Ricc"]) == ["x0"] and not namespace["result"].gaps.bugs


@pytest.mark.slow  # 10 s: the default run stays under 5 minutes
def test_large_models_example_runs():
    """The 'Large models' block: sparse A, a low-rank Riccati basis with its residual, DEIM
    for the exp term with a measured error, single shooting."""
    import scipy.sparse as sp

    code = re.search(r"## Large models.*?```python\n(.*?)```", README, re.S).group(1)
    namespace: dict = {}
    exec(compile("import numpy as np\nimport problems, reduction, workbench\n" + code,
                 "README large models", "exec"), namespace)
    assert sp.issparse(namespace["lin"].A)
    info = namespace["basis"].info
    assert info["solver"] == "lowrank" and info["residual"] < 1e-8
    model = namespace["model"]
    assert model.structure == "deim" and model.deim.reduced_error < 1e-3
    best = namespace["best"]
    assert best.formulation == "shooting" and best.success
    # the optimum beats no control on the same intervals
    x0, p = namespace["x0"], namespace["p"]
    free = _uncontrolled_cost(p, x0)
    assert best.cost < free


def _uncontrolled_cost(p, x0) -> float:
    import problems

    return problems.simulate(p, x0, 2.0, control=lambda t: p.set_point[1], method="radau",
                             dt=0.02, hold=0.1).cost
