"""End-to-end: ``python -m workbench paper --quick``, its JSON, findings, cache and report;
then ``--extended`` (the polynomial solver's columns) and ``--solver polynomial`` on the same
cache.

One module-scoped quick run (a few minutes on 2 cores) feeds every test here; the module is
marked slow (``python -m pytest -m slow``, the second step of ``.ci/run``).
"""
import json
import math
import os
import re
import pathlib
import shutil
import subprocess
import sys
from types import SimpleNamespace

import pytest

from workbench.paper.values import TABLE1, TABLE2
from workbench.report import fmt

pytestmark = pytest.mark.slow
ROOT = pathlib.Path(__file__).resolve().parents[1]
METHODS1 = ["POD", "PODadj", "BT", "Ricc"]
METHODS2 = ["Ricc", "POD", "BT", "PODadj"]
STATES = ["x01", "x02"]


def _workbench(*args, timeout=1200):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-m", "workbench", *map(str, args)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("quick")
    proc = _workbench("paper", "--quick", "--out", out, "--json", out / "paper.json", "--jobs", 2)
    load = lambda name: json.loads((out / name).read_text())  # noqa: E731
    return SimpleNamespace(out=out, proc=proc, t1=load("table1.json"),
                           t2=load("table2.json"), val=load("validation.json"),
                           paper=load("paper.json"))


def _finite(xs):
    return all(isinstance(x, float) and math.isfinite(x) for x in xs)


def test_quick_run_progress(quick):
    err = quick.proc.stderr
    assert "[paper] 0 of 63 cases from the cache, 63 to run on 2 Dask worker processes" in err
    assert "[paper] 63/63" in err and "elapsed" in err and "[paper] report:" in err
    assert "Traceback" not in err


def test_table1_json_layout(quick):
    t1 = quick.t1
    assert set(t1) == {"table", "settings", "rows"} and t1["table"] == "1"
    assert list(t1["rows"]) == METHODS1
    for m, row in t1["rows"].items():
        assert set(row) == {"hjb_error", "projection_error", "discretization_error", "paper"}
        for key in ("hjb_error", "projection_error", "discretization_error"):
            assert len(row[key]) == 4 and _finite(row[key]), (m, key, row[key])
            assert all(x >= 0 for x in row[key])
        assert row["paper"] == [TABLE1[m][r] for r in (1, 2, 3, 4)]
    assert t1["settings"]["kind"] == "StudySettings" and t1["settings"]["reduction"]["a"] == 0.2
    assert t1["settings"]["value_test"] == {"a": 0.2, "vectors": 50, "seed": 0}


def test_table2_json_layout(quick):
    t2 = quick.t2
    assert set(t2) == {"table", "study", "settings", "rows", "gaps", "paper", "beside"} and t2["table"] == "2"
    assert t2["study"] == "burgers"
    assert list(t2["rows"]) == METHODS2 + ["LQR", "uncontrolled", "open_loop", "LQR_snapped"]
    for m in METHODS2:
        assert list(t2["rows"][m]) == STATES
        for x in STATES:
            assert len(t2["rows"][m][x]) == 4 and _finite(t2["rows"][m][x])
        assert t2["paper"][m] == {x: [TABLE2[m][x][r] for r in (1, 2, 3, 4)] for x in STATES}
    for kind in ("LQR", "uncontrolled", "open_loop", "LQR_snapped"):
        assert list(t2["rows"][kind]) == STATES and _finite(list(t2["rows"][kind].values()))
    # the study's gaps are the validation's, which also has the exact minimizer's rows beside it
    assert {k: v for k, v in quick.val["rows"].items() if not k.endswith(" exact")} == t2["gaps"]
    [exact] = t2["beside"]
    assert (exact["solver"], exact["minimizer"], exact["ranks"], list(exact["rows"])) == (
        "grid", "exact", [1, 2, 3, 4], ["Ricc"])
    assert all(len(exact["rows"]["Ricc"][x]) == 4 and _finite(exact["rows"]["Ricc"][x]) for x in STATES)
    assert set(exact["gaps"]) == {f"Ricc l={r} exact" for r in (1, 2, 3, 4)}
    assert t2["paper"]["LQR"] == TABLE2["LQR"]
    # the paper subcommand's --json holds all three documents
    assert [d["table"] for d in quick.paper] == ["1", "2", "validation"]
    assert quick.paper[0] == quick.t1 and quick.paper[1] == quick.t2


def test_table1_projection_column_is_the_reduced_are_oracle(quick):
    """The projection column is exactly reduction.projection_errors (no HJB involved)."""
    import problems
    import reduction

    p = problems.advection_diffusion()
    X = reduction.cube_samples(p.n, 0.2, 50, seed=0)
    for m, make in (("Ricc", reduction.riccati_basis), ("BT", reduction.balanced_truncation)):
        basis = make(p, 2)
        assert quick.t1["rows"][m]["projection_error"][1] == pytest.approx(
            reduction.projection_errors(p, basis, X).mean, rel=1e-10)


def test_table1_findings_of_the_paper(quick):
    rows = quick.t1["rows"]
    e = {m: rows[m]["hjb_error"] for m in METHODS1}
    # Paper: POD-adjoint and the Riccati basis beat POD with an arbitrary input. Holds here.
    assert all(e["PODadj"][i] < e["POD"][i] for i in (1, 2, 3))  # l >= 2 (at l = 1 too, by luck)
    assert all(e["Ricc"][i] < e["POD"][i] for i in range(4))
    assert all(a > b for a, b in zip(e["Ricc"], e["Ricc"][1:]))  # Ricc improves with l
    assert e["Ricc"][3] < 0.05 and e["PODadj"][3] < 0.05
    # Paper: BT is the worst method at every l (0.58-1.0). NOT supported by our numbers: our
    # BT is the standard biorthogonal square-root method (the paper's printed S^(1/2)
    # formula is not biorthogonal), and its projection error is 0.13 at l = 2, 0.05 at l = 3.
    assert e["BT"][1] < e["POD"][1] and e["BT"][2] < 0.1
    # Error split: HJB error = projection (+/-) discretization, within their sum.
    for m in METHODS1:
        for i in range(4):
            h, p, d = rows[m]["hjb_error"][i], rows[m]["projection_error"][i], rows[m]["discretization_error"][i]
            assert abs(h - p) <= d * (1 + p) + 1e-12, (m, i + 1, h, p, d)


def test_table2_findings_of_the_paper(quick):
    rows = quick.t2["rows"]
    lqr, free = rows["LQR"], rows["uncontrolled"]
    for m in METHODS2:
        for x in STATES:
            assert all(c < free[x] for c in rows[m][x])  # every feedback beats doing nothing
    # Paper: Riccati and POD-adjoint feedbacks are near LQR for every l. From x01 (where the LQR
    # control stays inside the bounds) they are within 10 % of the held LQR cost here.
    for m in ("Ricc", "PODadj"):
        assert all(abs(c / lqr["x01"] - 1) < 0.10 for c in rows[m]["x01"])
    # Paper: POD at l = 1 is clearly worse. Holds here for both states.
    for x in STATES:
        assert rows["POD"][x][0] > max(rows["Ricc"][x][0], rows["PODadj"][x][0])
    # NOT supported: the paper's absolute values (LQR 0.2959 / 0.3786). Ours are 0.02 / 3.2:
    # the printed setup does not reproduce them; the report discusses it.
    assert lqr["x01"] < 0.1 * TABLE2["LQR"]["x01"] and lqr["x02"] > 5 * TABLE2["LQR"]["x02"]


def test_open_loop_optimum_bounds_every_bounded_feedback(quick):
    rows, val = quick.t2["rows"], quick.val
    assert val["bugs"] == []
    for x in STATES:
        opt = val["open_loop"][x]
        assert opt["success"] and opt["cost"] == rows["open_loop"][x]
        tol = val["rows"]["Ricc l=1"][x]["tolerance"]
        assert tol < 5e-3  # transcription error + rtol: small against the gaps of interest
        for m in METHODS2:
            for c in rows[m][x]:
                assert c >= opt["cost"] * (1 - tol)
        assert rows["uncontrolled"][x] >= opt["cost"]
    # The unbounded LQR law is not bounded below by the bounded optimum: from x02 its control
    # reaches |u| ~ 12 > 5 and it costs less. Reported as 'unbounded', not as a bug.
    assert rows["LQR"]["x02"] < rows["open_loop"]["x02"]
    assert val["rows"]["LQR"]["x02"]["verdict"] == "unbounded"
    assert val["rows"]["LQR"]["x01"]["verdict"] == "ok"  # |u| <= 1 from x01
    verdicts = {g[x]["verdict"] for name, g in val["rows"].items() if name != "LQR" for x in STATES}
    assert verdicts == {"ok"}


def test_report_and_figures(quick):
    report = (quick.out / "report.md").read_text()
    for needle in ("## Table 1", "## Table 2", "## Open-loop validation", "## Discussion", "## Settings",
                   "0.6426", "0.2959", "x'Px", "Quick settings"):
        assert needle in report, needle
    assert "PAPER.md" not in report and not re.search(r"issue #?\d", report)
    pngs = sorted((quick.out / "figures").glob("*.png"))
    assert [p.name[:4] for p in pngs] == [f"fig{i}" for i in range(1, 8)]
    for p in pngs:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
        assert f"figures/{p.name}" in report


def test_second_run_reuses_the_cache(quick):
    cache = quick.out / "cache"
    before = {p.name: p.stat().st_mtime_ns for p in cache.iterdir()}
    proc = _workbench("table2", "--quick", "--out", quick.out, "--json", quick.out / "again.json")
    assert "30 of 30 cases from the cache, 0 to run" in proc.stderr
    assert json.loads((quick.out / "again.json").read_text()) == quick.t2
    assert {p.name: p.stat().st_mtime_ns for p in cache.iterdir()} == before  # nothing rewritten
    assert "| HJB Ricc |" in proc.stdout


def test_corrupt_and_foreign_cache_files_are_reported_not_used(quick, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(quick.out / "cache", out / "cache")
    entries = sorted((out / "cache").glob("*.json"))
    docs = {p: json.loads(p.read_text())["settings"] for p in entries}
    t1 = [p for p, d in docs.items() if d["kind"] == "StudyCase" and d["value_test"] is not None
          and d["reduction"]["hjb"]["settings"]["scheme"] == "heun"]  # not the paper-scheme variant
    assert len(t1) == 16
    t1[0].write_text(t1[0].read_text()[:100])  # truncated JSON
    npz = t1[1].with_suffix(".npz")
    data = bytearray(npz.read_bytes())
    data[len(data) // 2] ^= 0xFF  # altered arrays
    npz.write_bytes(bytes(data))
    (out / "cache" / "README.txt").write_text("not mine")
    (out / "cache" / ".tmp-x1y2.json").write_text("{")
    proc = _workbench("table1", "--quick", "--out", out, "--json", out / "t1.json")
    err = proc.stderr
    assert "CacheWarning" in err
    assert t1[0].name in err and "unreadable JSON" in err
    assert t1[1].name in err and "checksum" in err
    assert "README.txt" in err and "not a cache entry" in err and "leftover temporary file" in err
    assert "15 of 17 cases from the cache, 2 to run" in err  # only the two damaged ones (+ the LQR row)
    assert json.loads((out / "t1.json").read_text())["rows"] == quick.t1["rows"]  # recomputed, same
    # the damaged entries were replaced by valid ones
    for p in t1[:2]:
        doc = json.loads(p.read_text())
        assert doc["settings"]["kind"] == "StudyCase"


def test_no_progress_silences_stderr(quick, tmp_path):
    proc = _workbench("table1", "--quick", "--out", quick.out, "--no-progress")
    assert proc.stderr == ""
    assert "| Ricc | 4 |" in proc.stdout


def test_validate_and_figures_subcommands_from_the_cache(quick, tmp_path):
    proc = _workbench("validate", "--quick", "--out", quick.out, "--json", tmp_path / "v.json")
    assert "30 of 30 cases from the cache, 0 to run" in proc.stderr
    assert json.loads((tmp_path / "v.json").read_text()) == quick.val
    assert "| Ricc l=1 |" in proc.stdout and "Flagged as bugs: 0." in proc.stdout
    proc = _workbench("figures", "--quick", "--out", quick.out, "--no-progress")
    assert len(proc.stdout.split()) == 7 and all(line.endswith(".png") for line in proc.stdout.split())


def test_exact_minimizer_rows_and_their_sentences(quick):
    """The exact rows are bounded feedbacks no better than the optimum, and the report's
    sentence on Ricc at l = 4 prints their gaps and the verdict they give."""
    val = quick.val["rows"]
    gaps = {x: 100 * val["Ricc l=4 exact"][x]["gap"] for x in STATES}
    assert all(val[f"Ricc l={r} exact"][x]["verdict"] == "ok" for r in (1, 2, 3, 4) for x in STATES)
    report = (quick.out / "report.md").read_text()
    within = "yes" if all(abs(g) <= 0.5 for g in gaps.values()) else "no"
    assert (f"Ricc at l = 4: x01 {gaps['x01']:+.3f} %, x02 {gaps['x02']:+.3f} %; within 0.5 % of the optimum "
            f"from every initial state: {within}.") in report
    assert "| HJB Ricc, exact minimizer |" in report


def test_extended_and_polynomial_tables_from_the_same_cache(quick, tmp_path):
    """``paper --extended`` adds the polynomial columns (l = 6, 8) and every method's exact
    rows, computing only those; ``table1 --solver polynomial`` runs Table 1 with the
    polynomial solver at l = 1, 2, 3, 4, 6, 8, reusing the l = 6, 8 cases."""
    proc = _workbench("paper", "--quick", "--extended", "--out", quick.out, "--json", tmp_path / "x.json")
    assert "[paper] 63 of 99 cases from the cache, 36 to run" in proc.stderr
    t1, t2, val = json.loads((tmp_path / "x.json").read_text())
    [poly1] = t1["beside"]
    assert (poly1["solver"], poly1["ranks"], list(poly1["rows"])) == ("polynomial", [6, 8], METHODS1)
    assert t1["rows"] == quick.t1["rows"] and t2["rows"] == quick.t2["rows"]  # the paper's cells unchanged
    assert [(b["solver"], b["minimizer"]) for b in t2["beside"]] == [
        ("grid", "exact"), ("polynomial", "set"), ("polynomial", "exact")]
    assert not val["bugs"] and "Ricc l=6 polynomial exact" in val["rows"]
    report = (quick.out / "report.md").read_text()
    assert "x01, l=6 (polynomial)" in report and "| 8 (polynomial) |" in report
    diff = {(m, r): abs(poly1["rows"][m]["hjb_error"][i] - poly1["rows"][m]["projection_error"][i])
            for m in METHODS1 for i, r in enumerate((6, 8))}
    (wm, wr), worst = max(diff.items(), key=lambda kv: kv[1])
    assert f"differs from the projection-only error by at most {fmt(worst)} ({wm}, l = {wr})" in report
    proc = _workbench("table1", "--quick", "--solver", "polynomial", "--out", quick.out, "--json",
                      tmp_path / "p1.json")
    assert "[table1] 9 of 25 cases from the cache, 16 to run" in proc.stderr
    p1 = json.loads((tmp_path / "p1.json").read_text())
    assert {e["solver"] for _, e in p1["settings"]["reduction"]["hjb"]} == {"polynomial"}
    assert p1["settings"]["reduction"]["ranks"] == [1, 2, 3, 4, 6, 8]
    assert all(p1["rows"][m]["hjb_error"][4:] == poly1["rows"][m]["hjb_error"] for m in METHODS1)
    assert "| Ricc | 8 |" in proc.stdout
