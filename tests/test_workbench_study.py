"""Studies of a problem the package does not ship: from a file on the command line, as a
function, on a Dask cluster started by the test; the report's sentences against the numbers;
path errors before any computation; Ctrl-C, SIGTERM and a killed parent."""
import dataclasses
import json
import math
import os
import pathlib
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import problems
from workbench import GridHJB
from workbench.cache import Cache
from workbench.cli import load_target
from workbench.report import findings, fmt, study_markdown
from workbench.settings import as_dict
from workbench.studies import StudySettings, study

ROOT = pathlib.Path(__file__).resolve().parents[1]

#: What a user writes: a problem and initial states in a file of their own.
USER_FILE = textwrap.dedent('''
    import casadi as ca
    import numpy as np
    import problems


    def make_problem():
        mesh = problems.Mesh1D.dirichlet(0.0, 1.0, n=12)
        w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
        rhs = 0.1 * (mesh.second_derivative() @ w) + 0.3 * ca.sin(w) + mesh.indicator(0.2, 0.5) * u
        z = mesh.average_weights(0.5, 0.9) @ w
        return problems.Problem(state=w, control=u, rhs=rhs, cost=10 * z**2 + 0.05 * u**2, output=z,
                                discount=0.5, control_bounds=(-2.0, 2.0), mesh=mesh, name="sine_reaction",
                                initial_states={"bump": 0.5 * np.sin(np.pi * mesh.x)})


    def states(problem):
        x = problem.mesh.x
        return {"bump": 0.5 * np.sin(np.pi * x), "step": 0.4 * (x < 0.5)}
''')
ARGS = ["--methods", "Ricc,POD", "--ranks", "1,2", "--grid", "21,9", "--controls", "11",
        "--T", "1", "--hold", "0.1", "--dt", "0.05"]
SETTINGS = dict(methods=("Ricc", "POD"), ranks=(1, 2), hjb={1: GridHJB(21), 2: GridHJB(9)}, controls=11, T=1.0,
                settings=StudySettings(hold=0.1, dt=0.05))


def _env():
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def _workbench(*args, cwd, timeout=600, check=True):
    proc = subprocess.run([sys.executable, "-m", "workbench", *map(str, args)], cwd=cwd, env=_env(),
                          capture_output=True, text=True, timeout=timeout)
    if check:
        assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


@pytest.fixture(scope="module")
def user(tmp_path_factory):
    """The user's file, and one study of it from the command line (in one process)."""
    d = tmp_path_factory.mktemp("user")
    (d / "my_pde.py").write_text(USER_FILE)
    out = d / "out"
    proc = _workbench("study", "my_pde.py:make_problem", "--initial-states", ":states", *ARGS,
                      "--out", out, "--json", d / "doc.json", "--jobs", 1, cwd=d)
    return dataclasses.make_dataclass("User", ["dir", "out", "proc", "doc"])(
        d, out, proc, json.loads((d / "doc.json").read_text()))


def test_study_of_a_user_problem_from_a_file(user):
    doc = user.doc
    assert set(doc) == {"study", "settings", "rows", "gaps", "diagnosis"} and doc["study"] == "sine_reaction"
    assert json.loads((user.out / "study.json").read_text()) == doc
    assert list(doc["rows"]) == ["Ricc", "POD", "LQR", "uncontrolled", "open_loop", "LQR_snapped"]
    for m in ("Ricc", "POD"):
        assert list(doc["rows"][m]) == ["bump", "step"]  # keyed by the initial states' names
        assert all(len(c) == 2 and all(np.isfinite(c)) for c in doc["rows"][m].values())
    for kind in ("LQR", "uncontrolled", "open_loop", "LQR_snapped"):
        assert set(doc["rows"][kind]) == {"bump", "step"}
    # the open-loop optimum bounds every bounded feedback held on its intervals
    for name, by_state in doc["gaps"].items():
        for x, g in by_state.items():
            assert g["verdict"] in ("ok", "unbounded"), (name, x, g)
            if g["bounded"]:
                assert g["cost"] >= g["optimum"] * (1 - g["tolerance"])
    for m in ("Ricc", "POD"):
        for x in ("bump", "step"):
            assert all(c < doc["rows"]["uncontrolled"][x] for c in doc["rows"][m][x])
    # why each feedback costs what it does: per method, per state a number per rank
    for m in ("Ricc", "POD"):
        d = doc["diagnosis"][m]
        for key in ("predicted_value", "reduced_cost", "reduced_uncontrolled", "reduced_snapped_lqr_l",
                    "snapped_lqr_l", "initial_projection_error"):
            assert list(d[key]) == ["bump", "step"] and all(len(v) == 2 and all(np.isfinite(v))
                                                            for v in d[key].values()), (m, key)
        # a stable problem: the reduced LQR law keeps the full linearization stable
        assert all(a < h for a, h in zip(d["abscissa"], d["half_discount"]))
    assert doc["settings"]["T"] == 1.0
    assert [(r, e["nodes"]) for r, e in doc["settings"]["reduction"]["hjb"]] == [(1, 21), (2, 9)]
    report = (user.out / "report.md").read_text()
    for needle in ("## Closed-loop costs", "| HJB Ricc |", "open-loop optimum", "## Gap", "## Findings",
                   "## Figures", "## Settings"):
        assert needle in report, needle
    pngs = sorted(p.name for p in (user.out / "figures").glob("*.png"))
    assert pngs == ["controls.png", "costs.png", "states.png"]
    assert all(f"figures/{p}" in report for p in pngs)
    assert "| HJB POD |" in user.proc.stdout and "Traceback" not in user.proc.stderr


def test_a_second_run_comes_from_the_cache(user):
    proc = _workbench("study", "my_pde.py:make_problem", "--initial-states", ":states", *ARGS,
                      "--out", user.out, "--json", user.dir / "again.json", "--no-progress", cwd=user.dir)
    assert proc.stderr == ""
    assert json.loads((user.dir / "again.json").read_text()) == user.doc


def test_another_out_directory_reuses_a_cache_passed_with_cache(user):
    proc = _workbench("study", "my_pde.py:make_problem", "--initial-states", ":states", *ARGS,
                      "--out", user.dir / "elsewhere", "--cache", user.out / "cache", "--jobs", 1,
                      "--json", user.dir / "elsewhere.json", cwd=user.dir)
    assert " 0 to run" in proc.stderr and not (user.dir / "elsewhere" / "cache").exists(), proc.stderr[-2000:]
    assert json.loads((user.dir / "elsewhere.json").read_text())["rows"] == user.doc["rows"]
    bad = _workbench("study", "my_pde.py:make_problem", *ARGS, "--cache", user.dir / "my_pde.py",
                     cwd=user.dir, check=False)
    assert bad.returncode == 2 and "--cache" in bad.stderr and "is a file, not a directory" in bad.stderr


@pytest.fixture(scope="module")
def problem_and_states(user):
    sys.path.insert(0, str(user.dir))
    try:
        p, module = load_target(str(user.dir / "my_pde.py") + ":make_problem")
    finally:
        sys.path.remove(str(user.dir))
    return p, module.states(p)


def test_study_function_on_a_local_cluster_started_by_the_test(user, problem_and_states):
    from distributed import LocalCluster

    p, states = problem_and_states
    few = dict(SETTINGS, methods=("Ricc",), settings=dataclasses.replace(
        SETTINGS["settings"], baselines=("LQR", "uncontrolled")))
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        res = study(p, states, jobs=cluster.scheduler_address, progress=False, **few)
    assert not any(r.cached for r in res.results)
    doc = res.to_json()
    assert list(doc["rows"]) == ["Ricc", "LQR", "uncontrolled"] and doc["gaps"] == {}
    for kind in doc["rows"]:
        assert doc["rows"][kind] == user.doc["rows"][kind]  # the same numbers as in one process, to the bit


def test_report_sentences_follow_the_numbers(user, problem_and_states):
    p, states = problem_and_states
    res = study(p, states, cache=Cache(user.out / "cache"), jobs=1, progress=False, **SETTINGS)
    assert all(r.cached for r in res.results + res.baseline_results)
    text = " ".join(findings(res))
    assert "The costs do not increase with the rank, from every initial state, for Ricc and POD." in text
    assert "From bump, 4 of 4 HJB feedbacks cost less than no control" in text
    # the same study with POD's l = 2 cost from 'step' raised above its l = 1 cost and above u = 0
    i = next(k for k, c in enumerate(res.cases) if (c.reduction.method, c.reduction.rank) == ("POD", 2))
    free = res.baseline("uncontrolled", "step").numbers["cost"]
    numbers = dict(res.results[i].numbers, cost=dict(res.results[i].numbers["cost"], step=2 * free),
                   outside=dict(res.results[i].numbers["outside"], step=0.42))
    results = list(res.results)
    results[i] = dataclasses.replace(results[i], numbers=numbers)
    worse = dataclasses.replace(res, results=results)
    text = " ".join(findings(worse))
    assert "for Ricc; they do somewhere for POD." in text
    assert ("From step, 3 of 4 HJB feedbacks cost less than no control "
            f"({fmt(free)}); POD l=2 cost as much or more than no control.") in text
    why = next(line for line in findings(worse) if line.startswith("Why POD l=2 from step"))
    assert why.startswith(f"Why POD l=2 from step costs as much or more than no control: ")
    assert f"it costs {fmt(2 * free)}, " in why and "reduction error along the closed loops" in why
    assert not any("costs as much or more" in line for line in findings(res))  # all beat u = 0 there
    assert "for Ricc and POD." not in text
    assert ("Warning: more than 10 % of the held samples lie outside the HJB box for POD l=2 from "
            "step (42 %)") in text
    assert "Warning: more than" not in " ".join(findings(res))


# -- arguments and paths are checked before anything runs ---------------------------------
def _main(user, args, capsys, monkeypatch):
    from workbench.cli import main

    monkeypatch.chdir(user.dir)
    monkeypatch.syspath_prepend(str(user.dir))
    capsys.readouterr()
    code = main([str(a) for a in args])
    return code, capsys.readouterr().err


@pytest.mark.parametrize("args, message", [
    (["--out", "afile"], r"--out afile: is a file, not a directory"),
    (["--out", "afile/sub"], r"--out afile/sub: cannot create the directory"),
    (["--out", "/proc/wb-test-out"], r"--out /proc/wb-test-out: cannot create the directory"),
    (["--json", "."], r"--json \.: is a directory; pass a file path"),
    (["--json", "afile/doc.json"], r"--json afile/doc.json: cannot create afile"),
    (["--hold", "0.03"], r"hold=0.03 must be a positive multiple of dt=0.05"),
    (["--ranks", "1,x"], r"--ranks '1,x': pass comma-separated integers"),
    (["--methods", "PCA"], r"methods entry must be one of \['POD', 'PODadj', 'BT', 'Ricc'\], got 'PCA'"),
    (["--jobs", "0"], r"--jobs 0: pass N >= 1"),
    (["--jobs", "2", "--scheduler", "tcp://127.0.0.1:1"], r"with --scheduler the existing cluster"),
    (["--solver", "polynomal"], r"solver must be one of \['grid', 'polynomial'\], got 'polynomal'"),
    (["--minimizer", "exakt"], r"minimizer must be one of \['set', 'exact'\], got 'exakt'"),
    (["--index-set", "hyperbolic"], r"--index-set goes with --degree N or N1,N2,\.\.\.; pass --degree too"),
    (["--degree", "x"], r"--degree 'x': pass N, N1,N2,\.\.\. or RANK:N\[:INDEX_SET\]"),
    (["--degree", "4,5,6"], r"--degree '4,5,6': pass one degree for all ranks or one per rank \(2 for ranks \[1, 2\]\)"),
    # the options of the other solver are refused, not ignored (ARGS pass --grid)
    (["--solver", "polynomial", "--degree", "4:6"],
     r"--grid is the grid solver's nodes per axis; pass --solver grid or drop --grid"),
    (["--degree", "2:4"], r"--degree is the polynomial solver's; pass --solver polynomial or drop --degree"),
    (["--controls", "0:1"], r"--controls '0:1': pass COUNT or LO:HI:COUNT"),
    (["--time-limit", "-5"], r"time_limit=-5.0 must be"),
    (["--solver", "polynomial", "--degree", "4", "--time-limit", "60"],
     r"--time-limit bounds the grid solver; the polynomial solver is bounded by its iterations"),
    (["--open-loop", "shoot"], r"formulation must be one of \['auto', 'collocation', 'shooting'\], "
                               r"got 'shoot'"),
])
def test_bad_arguments_exit_2_with_one_line_before_computing(user, args, message, capsys, monkeypatch):
    import re

    (user.dir / "afile").write_text("not a directory")
    out = ["--out", user.dir / "fresh"] if "--out" not in args else []
    code, err = _main(user, ["study", "my_pde.py:make_problem", "--initial-states", ":states", *ARGS,
                             *args, *out], capsys, monkeypatch)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1, err
    assert re.search(message, lines[0]), lines[0]
    assert lines[0].startswith("python -m workbench study: error: ")
    assert not (user.dir / "fresh" / "cache").exists()  # nothing computed, no cache opened


@pytest.mark.parametrize("target, message", [
    ("nofile.py:make_problem", "nofile.py: no such file"),
    ("my_pde.py:missing", "my_pde.py has no attribute 'missing'"),
    ("my_pde.py:states", "my_pde.py:states: the problem function must take no arguments"),
    ("no_such_module:f", "No module named 'no_such_module'"),
    ("burgerz", "pass MODULE_OR_FILE:FUNCTION"),
])
def test_bad_targets_exit_2(user, target, message, capsys, monkeypatch):
    code, err = _main(user, ["study", target, "--out", user.dir / "fresh"], capsys, monkeypatch)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert message in err


def test_paper_commands_check_paths_first(user, capsys, monkeypatch):
    (user.dir / "afile").write_text("not a directory")
    code, err = _main(user, ["table2", "--quick", "--out", "afile"], capsys, monkeypatch)
    assert code == 2 and err.strip() == "python -m workbench table2: error: --out afile: is a file, not a directory"
    code, err = _main(user, ["paper", "--quick", "--out", user.dir / "p", "--json", "."], capsys, monkeypatch)
    assert code == 2 and "--json .: is a directory" in err and not (user.dir / "p" / "cache").exists()
    for option, message in (("--solver", "solver must be one of ['grid', 'polynomial'], got 'polynomal'"),
                            ("--minimizer", "minimizer must be one of ['set', 'exact'], got 'polynomal'")):
        code, err = _main(user, ["table1", "--quick", option, "polynomal", "--out", user.dir / "p"], capsys,
                          monkeypatch)
        assert code == 2 and err.strip() == f"python -m workbench table1: error: {message}", err
        assert not (user.dir / "p" / "cache").exists()


# -- interruption -------------------------------------------------------------------------------
def _session(sid: int) -> list[int]:
    """Running processes of the session ``sid`` (the study and the workers it started)."""
    out = subprocess.run(["ps", "-e", "-o", "pid=,sid=,stat="], capture_output=True, text=True).stdout
    # zombies are not running (an exited child waiting for the container's init to reap it)
    return [int(p) for p, s, stat in (line.split() for line in out.splitlines())
            if int(s) == sid and not stat.startswith("Z")]


def _wait(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout  # a hang guard, not a timing assertion
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"{what} did not happen within {timeout} s")
        time.sleep(0.05)


def _terminal_signals() -> None:
    """SIGINT as in a terminal's foreground job. A test runner started in the background
    (``cmd &`` without job control) ignores SIGINT, and an ignored signal stays ignored in
    its children, where Ctrl-C could then not be tested."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start_study(user, out, *extra):
    """The user's study on 2 Dask workers, in a session of its own."""
    args = [sys.executable, "-m", "workbench", "study", "my_pde.py:make_problem", "--initial-states",
            ":states", *ARGS, "--out", str(out), "--jobs", "2", *extra]
    proc = subprocess.Popen(args, cwd=user.dir, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, preexec_fn=_terminal_signals)
    entries = lambda: len(list((out / "cache").glob("*.json"))) if (out / "cache").exists() else 0  # noqa: E731
    _wait(lambda: entries() >= 1 or proc.poll() is not None, 300, "a first finished case")
    assert proc.poll() is None, f"the study ended before it could be interrupted: {proc.communicate()}"
    assert len(_session(proc.pid)) >= 3  # the study and its two workers
    return proc, entries


@pytest.mark.parametrize("sig, code, word", [
    # SIGINT (17 s, with the resume) in the slow step: the default run stays under 5 minutes
    pytest.param(signal.SIGINT, 130, "interrupted", marks=pytest.mark.slow),
    (signal.SIGTERM, 143, "terminated"),
])
def test_interrupt_stops_at_once_without_orphans_and_resumes(user, tmp_path, sig, code, word):
    out = tmp_path / "out"
    proc, entries = _start_study(user, out)
    if sig == signal.SIGINT:
        os.killpg(proc.pid, sig)  # Ctrl-C at a terminal signals the whole foreground group
    else:
        os.kill(proc.pid, sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1] == (f"python -m workbench study: {word}; finished cases are cached, "
                                            "run the same command again to resume")
    _wait(lambda: not _session(proc.pid), 30, "the exit of every worker")
    if sig != signal.SIGINT:
        return
    done = entries()
    again = _workbench("study", "my_pde.py:make_problem", "--initial-states", ":states", *ARGS,
                       "--out", out, "--json", tmp_path / "doc.json", "--jobs", 1, cwd=user.dir)
    assert f"[sine_reaction] {done} of 12 cases from the cache, {12 - done} to run" in again.stderr
    assert json.loads((tmp_path / "doc.json").read_text()) == user.doc  # identical numbers after resuming


def test_a_killed_parent_takes_its_workers_with_it(user, tmp_path):
    proc, _ = _start_study(user, tmp_path / "out")
    os.kill(proc.pid, signal.SIGKILL)  # the study process we started, by its id
    proc.communicate(timeout=60)
    _wait(lambda: not _session(proc.pid), 60, "the exit of the orphaned workers")


# -- a parametric problem: studied at its parameters' defaults ------------------------------------
PARAMETRIC_FILE = textwrap.dedent('''
    import problems


    def small():
        return problems.parametric_burgers(n=8)


    def x01(problem):
        return {"x01": problem.initial_states["x01"]}
''')
FEW = dict(methods=("Ricc",), ranks=(1,), hjb={1: GridHJB(21)}, controls=11, T=1.0,
           settings=StudySettings(hold=0.1, dt=0.05, baselines=("LQR", "uncontrolled")))


@pytest.fixture(scope="module")
def parametric():
    import problems

    p = problems.parametric_burgers(n=8)
    return p, study(p, _x01(p), jobs=1, progress=False, **FEW)


def _x01(problem):
    return {"x01": problem.initial_states["x01"]}


def test_a_parametric_problem_is_studied_at_its_defaults(parametric):
    """``study`` of a parametric problem is the study of ``problem.at()``: the same numbers,
    to the bit, as the problem built with the default values; other values via ``at``."""
    import problems

    p, res = parametric
    assert res.name == "burgers[nu=0.2]" and res.problem.build().parameters == ()
    nominal = problems.burgers(n=8)
    nominal = study(nominal, _x01(nominal), jobs=1, progress=False, **FEW)
    assert res.to_json()["rows"] == nominal.to_json()["rows"]
    other = study(p.at(nu=0.25), _x01(p), jobs=1, progress=False, **FEW)
    assert other.name == "burgers[nu=0.25]"
    assert other.to_json()["rows"] == study(problems.burgers(n=8, nu=0.25), _x01(p), jobs=1, progress=False,
                                            **FEW).to_json()["rows"]
    assert other.to_json()["rows"] != res.to_json()["rows"]


def test_a_parametric_problem_from_the_command_line(parametric, tmp_path):
    p, res = parametric
    shipped, _ = load_target("problems:parametric_burgers")
    assert [a.name for a in shipped.parameters] == ["nu"]
    (tmp_path / "tiny.py").write_text(PARAMETRIC_FILE)
    _workbench("study", "tiny.py:small", "--initial-states", ":x01", "--methods", "Ricc", "--ranks", "1", "--grid", "21",
               "--controls", "11", "--T", "1", "--hold", "0.1", "--dt", "0.05", "--jobs", "1",
               "--out", tmp_path / "out", "--json", tmp_path / "doc.json", "--no-progress", cwd=tmp_path)
    doc = json.loads((tmp_path / "doc.json").read_text())
    assert doc["study"] == "burgers[nu=0.2]"
    ours = res.to_json()["rows"]
    for kind in ("Ricc", "LQR", "uncontrolled"):
        assert doc["rows"][kind] == ours[kind]  # the same numbers as the API's, to the bit
    assert {g["verdict"] for by_state in doc["gaps"].values() for g in by_state.values()} <= {"ok", "unbounded"}


# -- partial results: a failed case does not hide the others -------------------------------
UNSTABLE_FILE = textwrap.dedent('''
    import problems


    def unstable():
        return problems.allen_cahn(n=10)   # unstable origin: balanced truncation refuses it
''')


def test_a_failed_case_leaves_the_others_in_the_result_and_the_report(tmp_path):
    from workbench.sweep import SweepWarning

    p = problems.allen_cahn(n=10)
    x01 = {"bump": p.initial_states["bump"]}
    few = dict(methods=("Ricc", "BT"), ranks=(1,), hjb={1: GridHJB(21)}, controls=11, T=1.0,
               settings=StudySettings(hold=0.1, dt=0.05, baselines=("uncontrolled",)))
    with pytest.warns(SweepWarning, match=r"1 of 3 cases failed, their rows are NaN .*BT l=1: "
                                          r"ValueError: .*shift"):
        res = study(p, x01, jobs=1, progress=False, **few)
    [(name, error)] = res.failures
    assert name == "BT l=1" and error.startswith("ValueError: ") and "shift" in error
    assert math.isnan(res.costs("BT", "bump")[0]) and math.isfinite(res.costs("Ricc", "bump")[0])
    doc = res.to_json()
    assert doc["failures"] == {"BT l=1": error} and math.isfinite(doc["rows"]["Ricc"]["bump"][0])
    text = study_markdown(res)
    assert text.startswith("**1 case(s) failed**; their entries are `nan` below:\n\n- BT l=1: ValueError")
    # the command line writes the report and the JSON, then exits 1 naming the failure
    (tmp_path / "unstable.py").write_text(UNSTABLE_FILE)
    proc = _workbench("study", "unstable.py:unstable", "--methods", "Ricc,BT",
                      "--ranks", "1", "--grid", "21", "--controls", "11", "--T", "1", "--hold", "0.1",
                      "--dt", "0.05", "--jobs", "1", "--out", tmp_path / "out", "--no-progress",
                      cwd=tmp_path, check=False)
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert "1 case(s) failed, the report and JSON hold the others" in proc.stderr
    saved = json.loads((tmp_path / "out" / "study.json").read_text())
    assert list(saved["failures"]) == ["BT l=1"] and "BT l=1: ValueError" in (tmp_path / "out" / "report.md").read_text()
    # the shift the error asks for is a study option (--bt-shift on the command line)
    shifted = dict(few, settings=dataclasses.replace(
        few["settings"], reduction=dataclasses.replace(few["settings"].reduction, bt_shift=1.0)))
    ok = study(p, x01, jobs=1, progress=False, **shifted)
    assert ok.failures == [] and math.isfinite(ok.costs("BT", "bump")[0])
    assert ok.cases[1].reduction.bt_shift == 1.0 and "bt_shift" not in as_dict(res.cases[1].reduction)
    with pytest.raises(ValueError, match=r"bt_shift=-1.0 must be finite and >= 0"):
        dataclasses.replace(few["settings"].reduction, bt_shift=-1.0)


def test_a_study_reoptimizes_the_open_loop_from_a_feedback_that_beats_it():
    """An open-loop row that is not optimal (its numbers inflated by hand, as a worse local
    optimum would be) is beaten by the HJB feedback: the study re-optimizes from the
    feedback's control and replaces the row; the verdict is then ok."""
    from workbench.studies import confirm_violations

    p = problems.allen_cahn(n=10)
    settings = StudySettings(hold=0.1, dt=0.05, baselines=("uncontrolled", "open_loop"))
    res = study(p, {"bump": p.initial_states["bump"]}, methods=("Ricc",), ranks=(1,),
                hjb={1: GridHJB(41)}, controls=21, T=1.0, settings=settings, jobs=1, progress=False)
    ol = res.baseline("open_loop", "bump").numbers
    assert "reoptimized" not in ol and not res.gaps.bugs and res.gaps.notes == ()
    i = next(k for k, c in enumerate(res.baselines) if c.baseline == "open_loop")
    rows = list(res.baseline_results)
    rows[i] = dataclasses.replace(rows[i], numbers=dict(ol, cost=1.5 * ol["cost"], objective=1.5 * ol["cost"]))
    worse = dataclasses.replace(res, baseline_results=tuple(rows))
    assert [g.name for g in worse.gaps.bugs] == ["Ricc l=1"]
    fixed = confirm_violations(worse)
    again = fixed.baseline("open_loop", "bump").numbers
    assert again["reoptimized"].startswith("from Ricc l=1's control") and again["start"] == "Ricc l=1"
    assert again["cost"] == pytest.approx(ol["cost"], rel=1e-4) and not fixed.gaps.bugs
    assert any("was re-optimized from Ricc l=1's control" in line for line in findings(fixed))


def test_a_failing_diagnostic_run_gives_nan_and_never_fails_the_case():
    """Table 2 (quick), BT l = 1: the reduced model without control blows up from x02 (Radau's
    step falls below 1e-14 at t = 1.78); that diagnostic number is NaN, the case succeeds,
    and the paper's tables skip the diagnosis."""
    import math

    from workbench import cases
    from workbench.paper.settings import table2_problem, table2_settings
    from workbench.problemspec import ProblemSpec

    s = table2_settings(quick=True)
    assert s.reduction.diagnosis is False
    s = dataclasses.replace(s, reduction=dataclasses.replace(s.reduction, methods=("BT",), ranks=(1,),
                                                             diagnosis=True), figure_cases=())
    [case] = [c for c in s.cases(ProblemSpec.from_problem(table2_problem()))
              if getattr(c, "reduction", None) is not None and c.reduction.rank == 1]
    numbers, _ = cases.run_case(case)
    assert math.isnan(numbers["reduced_uncontrolled"]["x02"])
    assert math.isfinite(numbers["reduced_uncontrolled"]["x01"]) and math.isfinite(numbers["cost"]["x02"])


def test_time_limit_option_reaches_every_grid_solve():
    import argparse

    from workbench.cli import _hjb_table
    from workbench.solvers import QUIET_GRID

    table = _hjb_table(argparse.Namespace(solver=None, minimizer=None, time_limit=60.0), (1, 2), None, None)
    assert sorted(table) == [1, 2]
    assert all(s.settings == QUIET_GRID.replace(time_limit=60.0) for s in table.values())
    default = _hjb_table(argparse.Namespace(solver=None, minimizer=None, time_limit=None), (1,), None, None)
    assert default[1].settings.time_limit == QUIET_GRID.time_limit == 600.0
