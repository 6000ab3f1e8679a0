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
