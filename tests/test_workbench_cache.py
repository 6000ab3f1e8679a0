"""The workbench cache and sweep runner: keys, checksums, the code fingerprint, atomic
entries, reuse, resume, bad files, write failures, Dask."""
import json
import os
import pathlib
import shutil
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass, replace

import numpy as np
import pytest

import workbench.cache as cache_module
from workbench.cache import Cache, CacheWarning, canonical_json, code_version, source_files
from workbench.paper.settings import table1_settings
from workbench.problemspec import ProblemSpec
from workbench.settings import as_dict
from workbench.sweep import SweepError, SweepWarning, run_cases

ROOT = pathlib.Path(__file__).resolve().parents[1]
HERE = pathlib.Path(__file__).resolve().parent
CALLS: list = []  # cases computed in this process by _square


@dataclass(frozen=True)
class Toy:
    """A cheap picklable case."""

    x: float
    fail: bool = False


@dataclass(frozen=True)
class Doomed:
    """A case whose worker process is killed from outside (as by the kernel's OOM killer)."""

    parent: int


def _die(case: Doomed):
    if os.getpid() != case.parent:  # never in the test process itself
        os.kill(os.getpid(), 9)
    return {"y": 0.0}, {}


def _square(case: Toy):
    CALLS.append(case.x)
    if case.fail:
        raise RuntimeError(f"injected failure at x={case.x}")
    return {"y": case.x**2}, {"v": np.arange(3) * case.x}


def _chatty(case: Toy):
    # what a long case's solvers write: progress lines every iteration, and one other line
    for k in range(5):
        print(f"hjb.solve[policy]: iteration {k}, residual 1e-{k}", file=sys.stderr)
    print(f"a warning-like line from x={case.x}", file=sys.stderr, flush=True)
    print("a last line without its newline", file=sys.stderr, end="")
    return {"y": case.x}, {}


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
    s = table1_settings(quick=True)
    spec = ProblemSpec(name="p", fingerprint="0" * 64)
    c = Cache.__new__(Cache)  # key() needs only the version
    c.version = "v"
    keys = {(k.reduction.method, k.reduction.rank): c.key(as_dict(k)) for k in s.cases(spec)}
    table = {r: replace(e, nodes=e.nodes + 2) if r == 4 else e for r, e in s.reduction.hjb}
    s2 = replace(s, reduction=replace(s.reduction, hjb=table))
    keys2 = {(k.reduction.method, k.reduction.rank): c.key(as_dict(k)) for k in s2.cases(spec)}
    changed = {mk for mk in keys if keys[mk] != keys2[mk]}
    assert changed == {(m, 4) for m in s.reduction.methods}  # only the l = 4 cases see the grid change
    s3 = replace(s, reduction=replace(s.reduction, ranks=(1, 2)), figure_cases=())
    same = [k for k in s3.cases(spec) if (k.reduction.method, k.reduction.rank) not in s.figure_cases]
    assert same and all(c.key(as_dict(k)) == keys[(k.reduction.method, k.reduction.rank)] for k in same)
    other = ProblemSpec(name="p", fingerprint="1" * 64)  # another problem: every key changes
    assert not set(keys.values()) & {c.key(as_dict(k)) for k in s.cases(other)}
    assert "payload" not in json.dumps(as_dict(s.cases(spec)[0]))  # carried along, not hashed


def test_code_fingerprint_covers_every_imported_source_file():
    names = {str(p.relative_to(ROOT)) for p in source_files()}
    for needed in ("workbench/validation.py", "workbench/cases.py", "workbench/feedback.py",
                   "workbench/openloop.py", "workbench/pipeline.py", "problems/simulation.py",
                   "reduction/projection.py", "hjb/solver.py", "hjb/interpolation.py"):
        assert needed in names, needed
    for unrelated in ("workbench/report.py", "workbench/figures.py", "workbench/cli.py",
                      "workbench/sweep.py", "workbench/cache.py", "hjb/testing.py"):
        assert unrelated not in names, unrelated
    assert not any(n.startswith("workbench/paper/") for n in names)


def test_editing_an_imported_file_changes_the_code_version(tmp_path):
    for pkg in ("problems", "reduction", "hjb", "workbench"):
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    code = "import workbench.cache as c; print(c.code_version())"
    env = dict(os.environ, PYTHONPATH=str(tmp_path))

    def version():
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                             timeout=120, cwd=tmp_path)
        assert out.returncode == 0, out.stderr
        return out.stdout.strip()

    v0 = version()
    assert v0 == code_version()  # same files, same version
    path = tmp_path / "workbench" / "validation.py"
    path.write_text(path.read_text() + "\n# an edit\n")
    v1 = version()
    report = tmp_path / "workbench" / "report.py"  # not imported by the computation
    report.write_text(report.read_text() + "\n# an edit\n")
    assert v1 != v0 and version() == v1


def test_store_and_load_roundtrip_atomically(cache):
    settings = {"kind": "Toy", "x": 3.0}
    key = cache.store(settings, {"y": 9.0, "z": [float("nan"), float("inf")]}, {"v": np.arange(4.0)})
    files = sorted(p.name for p in cache.directory.iterdir())
    assert files == [f"{key}.json", f"{key}.npz"]  # no temporary files left
    hit = cache.load(settings)
    assert hit.cached and hit.numbers["y"] == 9.0
    assert np.isnan(hit.numbers["z"][0]) and hit.numbers["z"][1] == np.inf  # non-finite numbers kept
    np.testing.assert_array_equal(hit.arrays["v"], np.arange(4.0))
    json.loads(cache.paths(key)[0].read_text(), parse_constant=pytest.fail)  # strict JSON on disk
    assert cache.load({"kind": "Toy", "x": 4.0}) is None
    assert cache.scan()["valid"] == [key]


def test_bad_numbers_and_object_arrays_are_refused_before_writing(cache):
    with pytest.raises(TypeError, match=r"numbers\['a'\]\['b'\] is a set"):
        cache.store({"x": 1}, {"a": {"b": {1, 2}}})
    with pytest.raises(TypeError, match=r"arrays\['ragged'\] has dtype object"):
        cache.store({"x": 1}, {"y": 1.0}, {"ragged": np.array([np.zeros(2), np.zeros(3)], dtype=object)})
    assert list(cache.directory.iterdir()) == []  # nothing written, no orphan .npz


def _entry(cache, x=1.0):
    settings = {"kind": "Toy", "x": x}
    key = cache.store(settings, {"y": x * x, "cost": [0.25, 0.5]}, {"v": np.ones(2)})
    return settings, key


@pytest.mark.parametrize("damage, reason", [
    (lambda j, n: j.write_text('{"schema": 2, "code": '), "unreadable JSON"),
    (lambda j, n: j.write_text(json.dumps({"hello": "world"})), "missing fields"),
    (lambda j, n: n.write_bytes(n.read_bytes()[:-10] + b"0123456789"), "checksum"),
    (lambda j, n: n.unlink(), "missing"),
    (lambda j, n: j.write_text(j.read_text().replace('"x":1.0', '"x":2.0')), "hash to its file name"),
    (lambda j, n: j.write_text(j.read_text().replace('"cost":[0.25,0.5]', '"cost":[0.25,0.4]')),
     "numbers do not match their checksum"),
    (lambda j, n: j.write_text(j.read_text().replace('"cost":[0.25,0.5]', '"cost":[NaN,0.5]')),
     "numbers do not match their checksum"),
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


def test_an_edited_number_is_recomputed_by_the_sweep(cache):
    cases = [Toy(1.0), Toy(2.0)]
    run_cases("t", cases, _square, cache=cache, jobs=1, progress=False)
    jpath = cache.paths(cache.key(as_dict(Toy(2.0))))[0]
    jpath.write_text(jpath.read_text().replace('"y":4.0', '"y":5.0'))  # a hand edit of the stored number
    CALLS.clear()
    with pytest.warns(CacheWarning, match="numbers do not match their checksum"):
        res = run_cases("t", cases, _square, cache=cache, jobs=1, progress=False)
    assert CALLS == [2.0] and [r.numbers["y"] for r in res] == [1.0, 4.0]
    assert cache.load(as_dict(Toy(2.0))).numbers["y"] == 4.0  # the entry was rewritten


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
    assert cache.load(settings).numbers["y"] == 1.0  # the good entry is still used


def test_a_copied_entry_under_another_name_is_not_used(cache):
    settings, key = _entry(cache, 1.0)
    other = {"kind": "Toy", "x": 5.0}
    j, n = cache.paths(cache.key(other))
    j.write_text(cache.paths(key)[0].read_text())
    n.write_bytes(cache.paths(key)[1].read_bytes())
    with pytest.warns(CacheWarning, match="does not match its file name"):
        assert cache.load(other) is None


def test_entries_of_other_code_versions_are_stale(cache):
    _entry(cache)
    newer = Cache(cache.directory, version="newer")
    scan = newer.scan()
    assert scan["valid"] == [] and len(scan["stale"]) == 1
    assert newer.load({"kind": "Toy", "x": 1.0}) is None


def test_a_failed_cache_write_keeps_the_results(cache, monkeypatch):
    def disk_full(path, data):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(cache_module, "_write_atomic", disk_full)
    with pytest.warns(SweepWarning, match=r"2 cache entries could not be written \(OSError: \[Errno 28\] "
                                          r"No space left on device\); their results are kept for this run "
                                          r"only: Toy \([0-9a-f]{12}\), Toy \([0-9a-f]{12}\)$") as record:
        res = run_cases("t", [Toy(1.0), Toy(3.0)], _square, cache=cache, jobs=1, progress=False)
    assert [r.numbers["y"] for r in res] == [1.0, 9.0] and not any(r.cached for r in res)
    assert len(record) == 1  # one line for all entries
    assert list(cache.directory.iterdir()) == []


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


def test_progress_lines_go_to_stderr(cache, capsys):
    run_cases("prog", [Toy(1.0)], _square, cache=cache, jobs=1)
    err = capsys.readouterr().err
    assert "[prog] 0 of 1 cases from the cache" in err and "[prog] 1/1" in err
    run_cases("prog", [Toy(1.0)], _square, cache=cache, jobs=1, progress=False)
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("every, shown", [(0.0, 5), (1e9, 0)])
def test_a_running_case_writes_with_its_label_and_paced_progress(cache, capsys, monkeypatch, every, shown):
    import workbench.sweep as sweep

    monkeypatch.setattr(sweep, "CASE_PROGRESS_EVERY", every)
    run_cases("chat", [Toy(3.0)], _chatty, cache=cache, jobs=1)
    err = capsys.readouterr().err.splitlines()
    assert "[chat] Toy: a warning-like line from x=3.0" in err
    assert sum(line.startswith("[chat] Toy: hjb.solve[policy]: iteration") for line in err) == shown
    assert not any(line.startswith("hjb.solve") for line in err)  # none without the label
    assert "[chat] Toy: a last line without its newline" in err
    run_cases("chat", [Toy(4.0)], _chatty, cache=cache, jobs=1, progress=False)
    assert "[chat]" not in capsys.readouterr().err  # progress off: stderr left alone


def test_jobs_are_checked_and_capped(cache):
    with pytest.raises(ValueError, match="jobs=0 must be a positive int"):
        run_cases("j", [Toy(1.0)], _square, cache=cache, jobs=0, progress=False)
    with pytest.raises(ValueError, match="with scheduler= the existing cluster's workers run the cases"):
        run_cases("j", [Toy(1.0)], _square, cache=cache, jobs=2, scheduler="tcp://127.0.0.1:1", progress=False)
    with pytest.warns(SweepWarning, match=r"jobs=1000 exceeds the \d+ available cores.*at most 1 start"):
        run_cases("j", [Toy(7.0)], _square, cache=cache, jobs=1000, progress=False)


def test_dask_sweep_matches_serial_and_only_the_client_writes(tmp_path, monkeypatch):
    # the workers import this module to unpickle Toy and _square
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(HERE), str(ROOT), os.environ.get("PYTHONPATH", "")]))
    cases = [Toy(float(x)) for x in range(5)]
    writes = []
    original = cache_module._write_atomic
    monkeypatch.setattr(cache_module, "_write_atomic",
                        lambda path, data: (writes.append(os.getpid()), original(path, data)))
    par = run_cases("p", cases, _square, cache=Cache(tmp_path / "a", version="t"), jobs=2, progress=False)
    ser = run_cases("s", cases, _square, cache=Cache(tmp_path / "b", version="t"), jobs=1, progress=False)
    assert [r.numbers["y"] for r in par] == [r.numbers["y"] for r in ser] == [0.0, 1.0, 4.0, 9.0, 16.0]
    for a, b in zip(par, ser):
        np.testing.assert_array_equal(a.arrays["v"], b.arrays["v"])
    assert set(writes) == {os.getpid()} and len(writes) == 4 * len(cases)  # json + npz, here only
    again = run_cases("p", cases, _square, cache=Cache(tmp_path / "a", version="t"), jobs=2, progress=False)
    assert all(r.cached for r in again)


def _malloc_setting(case: Toy):
    return {"trim_threshold_set": float("MALLOC_TRIM_THRESHOLD_" in os.environ), "pid": float(os.getpid())}, {}


def test_workers_keep_glibc_malloc_defaults(monkeypatch):
    # Dask's default MALLOC_TRIM_THRESHOLD_ turns off glibc's dynamic mmap threshold: every
    # array above 128 KiB would then be a fresh mmap whose pages fault in (a third of the
    # paper run's CPU time in the kernel)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(HERE), str(ROOT), os.environ.get("PYTHONPATH", "")]))
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)  # a cluster started by another test sets it here
    res = run_cases("m", [Toy(1.0), Toy(2.0)], _malloc_setting, cache=None, jobs=2, progress=False)
    assert all(r.numbers["pid"] != os.getpid() for r in res)  # ran on the workers
    assert [r.numbers["trim_threshold_set"] for r in res] == [0.0, 0.0]
    assert "MALLOC_TRIM_THRESHOLD_" not in os.environ  # nor set here by the embedded nannies


def test_a_killed_worker_is_reported_as_such(tmp_path, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(HERE), str(ROOT), os.environ.get("PYTHONPATH", "")]))
    with pytest.raises(SweepError, match=r"1 of 2 k cases failed .*Doomed: its worker process died \(killed by "
                                         r"the system, e.g. out of memory"):
        run_cases("k", [Doomed(os.getpid()), Toy(2.0)], lambda c: _die(c) if isinstance(c, Doomed) else _square(c),
                  cache=None, jobs=2, progress=False)


KILLED_SWEEP = textwrap.dedent("""
    import sys, time
    from dataclasses import dataclass
    from workbench.cache import Cache
    from workbench.sweep import run_cases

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


def _entries(directory):
    """Complete cache entries (a write interrupted by the kill leaves a hidden .tmp file)."""
    return [p for p in directory.glob("*.json") if not p.name.startswith(".")]


@pytest.mark.slow  # 13 s: three script runs, each with its own Dask cluster
def test_killed_sweep_resumes_where_it_stopped(tmp_path):
    script = tmp_path / "sweep.py"
    script.write_text(KILLED_SWEEP)
    cache_dir = tmp_path / "cache"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, str(script), str(cache_dir), "1"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if cache_dir.exists() and len(_entries(cache_dir)) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, f"the sweep ended before it could be interrupted: {proc.communicate()}"
    proc.kill()  # the process we started, by its handle
    proc.communicate()
    done = len(_entries(cache_dir))
    assert 2 <= done < 6
    out = subprocess.run([sys.executable, str(script), str(cache_dir), "2"], env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert f"{done} of 6 cases from the cache, {6 - done} to run" in out.stderr
    assert len(_entries(cache_dir)) == 6
    out3 = subprocess.run([sys.executable, str(script), str(cache_dir), "2"], env=env,
                          capture_output=True, text=True, timeout=300)
    assert "6 of 6 cases from the cache, 0 to run" in out3.stderr
    assert out3.stdout == out.stdout == "[0, 1, 4, 9, 16, 25]\n"


@pytest.mark.slow  # 8 s: a script's Dask workers that fail to start
def test_a_script_without_main_guard_gets_a_clear_error(tmp_path):
    script = tmp_path / "unguarded.py"
    script.write_text(KILLED_SWEEP.replace('if __name__ == "__main__":\n', "if True:\n"))
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, str(script), str(tmp_path / "cache"), "2"], env=env,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode != 0
    assert "if __name__ == \"__main__\":" in out.stderr.splitlines()[-1]


def test_a_case_keys_its_own_states_so_another_state_set_reuses_it(tmp_path):
    """The key holds the problem without its initial states (``ProblemSpec.dynamics``) and the
    digests of the states a case uses: adding a state reruns only what depends on it."""
    import problems
    from workbench import GridHJB
    from workbench.studies import StudySettings, study

    p = problems.allen_cahn(n=10)
    bump = p.initial_states["bump"]
    s = StudySettings(hold=0.1, dt=0.05, baselines=("uncontrolled", "LQR"))
    kw = dict(methods=("Ricc",), ranks=(1,), hjb={1: GridHJB(41)}, controls=11, T=1.0, settings=s,
              jobs=1, progress=False, cache=Cache(tmp_path / "c"))
    one = study(p, {"bump": bump}, **kw)
    two = study(p, {"bump": bump, "other": 0.3 * bump}, **kw)
    assert {(b.baseline, b.initial_state): r.cached for b, r in zip(two.baselines, two.baseline_results)} == {
        ("LQR", "bump"): True, ("uncontrolled", "bump"): True, ("LQR", "other"): False,
        ("uncontrolled", "other"): False}
    assert not two.results[0].cached  # its trajectory box spans the new state too
    assert two.baseline("LQR", "bump").numbers["cost"] == one.baseline("LQR", "bump").numbers["cost"]
    changed = study(p, {"bump": 0.9 * bump}, **kw)  # same name, other values: a new key
    assert not any(r.cached for r in changed.baseline_results + changed.results)
    spec_a, spec_b = (ProblemSpec.from_problem(problems.allen_cahn(n=10).at()), two.problem)
    assert spec_a.dynamics == spec_b.dynamics and spec_a.fingerprint != spec_b.fingerprint
    assert "fingerprint" not in as_dict(spec_b) and as_dict(spec_b)["dynamics"] == spec_b.dynamics
