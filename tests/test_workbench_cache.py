"""The workbench cache and sweep runner: keys, atomic entries, reuse, resume, bad files."""
import json
import os
import pathlib
import subprocess
import sys
import textwrap
import time
import warnings
from dataclasses import dataclass, replace

import numpy as np
import pytest

from workbench.cache import Cache, CacheWarning, canonical_json, code_version
from workbench.settings import Table1Settings, Table2Settings, as_dict
from workbench.sweep import SweepError, run_cases

ROOT = pathlib.Path(__file__).resolve().parents[1]
CALLS: list = []  # cases computed in this process by _square


@dataclass(frozen=True)
class Toy:
    """A cheap picklable case."""

    x: float
    fail: bool = False


def _square(case: Toy):
    CALLS.append(case.x)
    if case.fail:
        raise RuntimeError(f"injected failure at x={case.x}")
    return {"y": case.x**2}, {"v": np.arange(3) * case.x}


@pytest.fixture
def cache(tmp_path):
    return Cache(tmp_path / "cache", version="test")


def test_key_is_canonical_and_versioned(cache):
    a = {"b": 1, "a": [1.0, 2.0]}
    assert cache.key(a) == cache.key({"a": [1.0, 2.0], "b": 1})
    assert cache.key(a) != cache.key({"a": [1.0, 2.0], "b": 2})
    assert Cache(cache.directory, version="other").key(a) != cache.key(a)
    assert canonical_json(a) == '{"a":[1.0,2.0],"b":1}'
    assert len(code_version()) == 16


def test_case_keys_change_only_with_their_own_settings():
    s = Table1Settings.quick()
    c = Cache.__new__(Cache)  # key() needs only the version
    c.version = "v"
    keys = {(k.method, k.rank): c.key(as_dict(k)) for k in s.cases()}
    s2 = replace(s, grid=tuple((r, n + 2) if r == 4 else (r, n) for r, n in s.grid))
    keys2 = {(k.method, k.rank): c.key(as_dict(k)) for k in s2.cases()}
    changed = {mk for mk in keys if keys[mk] != keys2[mk]}
    assert changed == {(m, 4) for m in s.methods}  # only the l = 4 cases see the grid change
    # the ranks swept do not enter a case's key
    s3 = replace(s, ranks=(1, 2))
    assert all(c.key(as_dict(k)) == keys[(k.method, k.rank)] for k in s3.cases())


def test_store_and_load_roundtrip_atomically(cache):
    settings = {"kind": "Toy", "x": 3.0}
    key = cache.store(settings, {"y": 9.0}, {"v": np.arange(4.0)})
    files = sorted(p.name for p in cache.directory.iterdir())
    assert files == [f"{key}.json", f"{key}.npz"]  # no temporary files left
    hit = cache.load(settings)
    assert hit.cached and hit.numbers == {"y": 9.0}
    np.testing.assert_array_equal(hit.arrays["v"], np.arange(4.0))
    assert cache.load({"kind": "Toy", "x": 4.0}) is None
    assert cache.scan()["valid"] == [key]


def _entry(cache, x=1.0):
    settings = {"kind": "Toy", "x": x}
    key = cache.store(settings, {"y": x * x}, {"v": np.ones(2)})
    return settings, key


@pytest.mark.parametrize("damage, reason", [
    (lambda j, n: j.write_text('{"schema": 1, "code": '), "unreadable JSON"),
    (lambda j, n: j.write_text(json.dumps({"hello": "world"})), "missing fields"),
    (lambda j, n: n.write_bytes(n.read_bytes()[:-10] + b"0123456789"), "checksum"),
    (lambda j, n: n.unlink(), "missing"),
    (lambda j, n: j.write_text(j.read_text().replace('"x":1.0', '"x":2.0')), "hash to its file name"),
])
def test_corrupt_entries_are_reported_and_not_used(cache, damage, reason):
    settings, key = _entry(cache)
    jpath, npath = cache.paths(key)
    damage(jpath, npath)
    with pytest.warns(CacheWarning, match=reason):
        assert cache.load(settings) is None
    with pytest.warns(CacheWarning, match=reason):
        scan = cache.scan()
    assert scan["valid"] == [] and scan["corrupt"] == [jpath.name]


def test_foreign_files_are_reported_and_never_crash(cache):
    settings, key = _entry(cache)
    (cache.directory / "notes.txt").write_text("mine")
    (cache.directory / ".tmp-abc.json").write_text("{")
    (cache.directory / ("f" * 64 + ".npz")).write_bytes(b"not an npz")
    (cache.directory / "sub").mkdir()
    with pytest.warns(CacheWarning) as record:
        scan = cache.scan()
    text = " ".join(str(w.message) for w in record)
    assert "notes.txt" in text and "not a cache entry" in text
    assert "leftover temporary file" in text and "orphan arrays" in text
    assert scan["valid"] == [key]
    assert len(scan["foreign"]) == 4
    assert cache.load(settings).numbers == {"y": 1.0}  # the good entry is still used


def test_a_copied_entry_under_another_name_is_not_used(cache):
    settings, key = _entry(cache, 1.0)
    other = {"kind": "Toy", "x": 5.0}
    j, n = cache.paths(cache.key(other))
    j.write_text(cache.paths(key)[0].read_text())
    n.write_bytes(cache.paths(key)[1].read_bytes())
    with pytest.warns(CacheWarning, match="does not match its file name"):
        assert cache.load(other) is None


def test_entries_of_other_code_versions_are_stale(cache, tmp_path):
    _entry(cache)
    newer = Cache(cache.directory, version="newer")
    scan = newer.scan()
    assert scan["valid"] == [] and len(scan["stale"]) == 1
    assert newer.load({"kind": "Toy", "x": 1.0}) is None


def test_sweep_reuses_and_resumes(cache):
    cases = [Toy(1.0), Toy(2.0, fail=True), Toy(3.0)]
    CALLS.clear()
    with pytest.raises(SweepError, match="1 of 3 test cases failed"):
        run_cases("test", cases, _square, cache=cache, jobs=1, progress=False)
    assert CALLS == [1.0, 2.0, 3.0]
    # resumed: the two finished cases come from the cache, only the failed one runs again
    CALLS.clear()
    fixed = [Toy(1.0), Toy(2.0), Toy(3.0)]
    res = run_cases("test", fixed, _square, cache=cache, jobs=1, progress=False)
    assert CALLS == [2.0]
    assert [r.cached for r in res] == [True, False, True]
    CALLS.clear()
    again = run_cases("test", fixed, _square, cache=cache, jobs=1, progress=False)
    assert CALLS == [] and all(r.cached for r in again)
    assert [r.numbers["y"] for r in again] == [1.0, 4.0, 9.0]


def test_parallel_sweep_matches_serial(tmp_path):
    cases = [Toy(float(x)) for x in range(4)]
    par = run_cases("p", cases, _square, cache=Cache(tmp_path / "a", version="t"), jobs=2, progress=False)
    ser = run_cases("s", cases, _square, cache=Cache(tmp_path / "b", version="t"), jobs=1, progress=False)
    assert [r.numbers["y"] for r in par] == [r.numbers["y"] for r in ser] == [0.0, 1.0, 4.0, 9.0]
    for a, b in zip(par, ser):
        np.testing.assert_array_equal(a.arrays["v"], b.arrays["v"])


def test_progress_lines_go_to_stderr(cache, capsys):
    run_cases("prog", [Toy(1.0)], _square, cache=cache, jobs=1)
    err = capsys.readouterr().err
    assert "[prog] 0 of 1 cases from the cache" in err and "[prog] 1/1" in err
    run_cases("prog", [Toy(1.0)], _square, cache=cache, jobs=1, progress=False)
    assert capsys.readouterr().err == ""


KILLED_SWEEP = textwrap.dedent("""
    import sys, time
    from dataclasses import dataclass
    from workbench import Cache, run_cases

    @dataclass(frozen=True)
    class Slow:
        x: int

    def slow(case):
        time.sleep(0.4)
        return {"y": case.x ** 2}, {}

    if __name__ == "__main__":
        res = run_cases("slow", [Slow(i) for i in range(6)], slow, cache=Cache(sys.argv[1]),
                        jobs=int(sys.argv[2]))
        print([r.numbers["y"] for r in res])
""")


def test_killed_sweep_resumes_where_it_stopped(tmp_path):
    script = tmp_path / "sweep.py"
    script.write_text(KILLED_SWEEP)
    cache_dir = tmp_path / "cache"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, str(script), str(cache_dir), "1"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if cache_dir.exists() and len(list(cache_dir.glob("*.json"))) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, f"the sweep ended before it could be interrupted: {proc.communicate()}"
    proc.kill()  # the process we started, by its handle
    proc.communicate()
    done = len(list(cache_dir.glob("*.json")))
    assert 2 <= done < 6
    out = subprocess.run([sys.executable, str(script), str(cache_dir), "2"], env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert f"{done} of 6 cases from the cache, {6 - done} to run" in out.stderr
    assert len(list(cache_dir.glob("*.json"))) == 6
    # a third run computes nothing
    out3 = subprocess.run([sys.executable, str(script), str(cache_dir), "2"], env=env,
                          capture_output=True, text=True, timeout=300)
    assert "6 of 6 cases from the cache, 0 to run" in out3.stderr
    assert out3.stdout == out.stdout == "[0, 1, 4, 9, 16, 25]\n"


def test_settings_validation_names_the_argument():
    with pytest.raises(ValueError, match=r"methods entry must be one of \['POD', 'PODadj', 'BT', 'Ricc'\], got 'PCA'"):
        Table1Settings(methods=("PCA",))
    with pytest.raises(ValueError, match=r"grid has no nodes-per-axis entry for ranks \[5\]"):
        Table1Settings(ranks=(1, 5))
    with pytest.raises(ValueError, match=r"box must be one of \['paper', 'trajectories'\]"):
        Table2Settings(box="cube")
    with pytest.raises(ValueError, match="hold=0.015 must be a positive multiple of dt=0.01"):
        Table2Settings(dt=0.01, hold=0.015)
    with pytest.raises(TypeError, match="hjb_options"):
        Table1Settings(hjb_options={"initial_policy": object()})
    s = Table1Settings(hjb_options={"tol": 1e-7, "interpolation": "linear"})
    assert s.hjb_options == (("interpolation", "linear"), ("tol", 1e-7))
    with pytest.raises(Exception):
        s.a = 0.3  # frozen
