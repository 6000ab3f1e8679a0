"""The README's set-up commands and quick start stay true."""
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_readme_starts_with_the_two_setup_commands():
    block = re.search(r"```bash\n(.*?)```", README, re.S).group(1).strip().splitlines()
    assert len(block) == 2
    assert block[0].startswith("pip install -e . && python -m workbench")
    assert block[1].split("#")[0].strip() == 'pip install -e ".[test]" && python -m pytest'
    ci = (ROOT / ".ci" / "run").read_text()
    assert 'pip install -e ".[test]" && python -m pytest' in ci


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
