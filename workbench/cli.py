"""Command line: ``python -m workbench {demo,table1,table2,validate,figures,paper}``.

Results are cached under ``OUT/cache`` (re-runs reuse them, an interrupted run resumes);
tables go to stdout and ``OUT/*.json``, progress to stderr.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time
import warnings

__all__ = ["main", "COMMANDS"]

COMMANDS = ("demo", "table1", "table2", "validate", "figures", "paper")
_HELP = {
    "demo": "build, linearize and simulate the shipped problems",
    "table1": "Table 1: value-function errors on the linear example (+ projection/solver split)",
    "table2": "Table 2: closed-loop costs on Burgers (+ LQR, uncontrolled, open-loop rows)",
    "validate": "gap of every Table 2 feedback to the open-loop optimum; flags bugs",
    "figures": "the paper's six figures and the error-split figure (PNG)",
    "paper": "all of the above and OUT/report.md",
}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m workbench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, metavar="{" + ",".join(COMMANDS) + "}")
    for name in COMMANDS:
        p = sub.add_parser(name, help=_HELP[name], description=_HELP[name])
        if name == "demo":
            continue
        p.add_argument("--quick", action="store_true",
                       help="small grids and a coarse hold (under 2 minutes on 2 cores; for tests)")
        p.add_argument("--out", type=pathlib.Path, default=None,
                       help="output directory (default: results, or results/quick with --quick)")
        p.add_argument("--json", type=pathlib.Path, default=None, metavar="PATH",
                       help="also write the result as JSON to PATH (figures, paper: a list of the "
                            "table 1, table 2 and validation documents)")
        p.add_argument("--jobs", type=int, default=None, metavar="N",
                       help="worker processes (default: the available cores)")
        p.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")
    return parser


def _settings(quick: bool):
    from .settings import Table1Settings, Table2Settings

    if quick:
        return Table1Settings.quick(), Table2Settings.quick()
    return Table1Settings.paper(), Table2Settings.paper()


def paper_scheme(settings):
    """Table 1 settings with the paper's HJB scheme: multilinear interpolation, Euler foot."""
    from dataclasses import replace

    return replace(settings, hjb_options=dict(settings.hjb_options, interpolation="linear",
                                              scheme="euler"),
                   figure_rank=0)  # no control-figure runs: the figures use the main Table 1


def _write_json(path: pathlib.Path, doc) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1, allow_nan=True))


def run(args: argparse.Namespace, *, stdout=None) -> dict:
    """Execute a parsed non-demo command; returns the JSON documents it produced."""
    from .cache import Cache, CacheWarning
    from .figures import make_figures
    from .report import (summary_markdown, table1_markdown, table2_markdown, validation_markdown,
                         write_report)
    from .experiments import run_experiments
    from .sweep import Progress
    from .validation import validate_table2

    stdout = stdout or sys.stdout
    if args.jobs is not None and args.jobs < 1:
        raise SystemExit(f"--jobs {args.jobs}: pass N >= 1 worker processes")
    out = args.out or pathlib.Path("results/quick" if args.quick else "results")
    out.mkdir(parents=True, exist_ok=True)
    progress = Progress(not args.no_progress)
    cache = Cache(out / "cache")
    with warnings.catch_warnings():
        warnings.simplefilter("always", CacheWarning)
        scan = cache.scan()
    progress(f"[cache] {cache.directory}: {len(scan['valid'])} entries of this code version, "
             f"{len(scan['stale'])} of other versions (ignored), {len(scan['corrupt'])} corrupt and "
             f"{len(scan['foreign'])} foreign files (reported, ignored)")
    s1, s2 = _settings(args.quick)
    cmd = args.command
    docs: dict = {}
    timings: dict = {}
    v = None
    kw = dict(cache=cache, jobs=args.jobs, progress=progress)
    start = time.perf_counter()
    want1 = cmd in ("table1", "figures", "paper")
    want2 = cmd in ("table2", "validate", "figures", "paper")
    variants = (paper_scheme(s1),) if cmd == "paper" else ()  # report column only
    ran = run_experiments(s1 if want1 else None, s2 if want2 else None, variants=variants,
                          name=cmd, **kw)
    t1, t2 = ran.table1, ran.table2
    variant = ran.variants[0] if ran.variants else None
    timings["sweep"] = time.perf_counter() - start
    if t1 is not None:
        docs["table1"] = t1.to_json()
        _write_json(out / "table1.json", docs["table1"])
        if cmd == "table1":
            print(table1_markdown(t1), file=stdout)
    if t2 is not None:
        docs["table2"] = t2.to_json()
        _write_json(out / "table2.json", docs["table2"])
        if cmd == "table2":
            print(table2_markdown(t2), file=stdout)
    if cmd in ("validate", "paper"):
        v = validate_table2(t2, rtol=s2.validation_rtol)
        docs["validation"] = v.to_json({"rtol": s2.validation_rtol, "intervals": s2.intervals,
                                        "hold": s2.hold})
        _write_json(out / "validation.json", docs["validation"])
        if cmd == "validate":
            print(validation_markdown(v, t2), file=stdout)
        for g in v.bugs:
            progress(f"[validate] {g.message}")
    figures = []
    if cmd in ("figures", "paper"):
        t = time.perf_counter()
        figures = make_figures(t1, t2, out=out / "figures")
        timings["figures"] = time.perf_counter() - t
        progress(f"[figures] {len(figures)} PNG files in {out / 'figures'} ({timings['figures']:.1f} s)")
        if cmd == "figures":
            print("\n".join(str(f) for f in figures), file=stdout)
    if cmd == "paper":
        timings["total"] = time.perf_counter() - start
        docs["table1_paper_scheme"] = variant.to_json()
        _write_json(out / "table1_paper_scheme.json", docs["table1_paper_scheme"])
        path = write_report(out, t1=t1, t2=t2, v=v, variant=variant, figures=figures,
                            timings=timings, quick=args.quick)
        (out / "summary.md").write_text(summary_markdown(t1, t2))
        print(table1_markdown(t1, variant), file=stdout)
        print(file=stdout)
        print(table2_markdown(t2), file=stdout)
        print(file=stdout)
        print(validation_markdown(v, t2), file=stdout)
        progress(f"[paper] report: {path} (total {timings['total']:.0f} s)")
    if args.json is not None:
        single = {"table1": "table1", "table2": "table2", "validate": "validation"}
        doc = docs[single[cmd]] if cmd in single else [
            docs[k] for k in ("table1", "table2", "validation") if k in docs]
        _write_json(args.json, doc)
    return docs


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m workbench``."""
    args = _parser().parse_args(argv)
    if args.command == "demo":
        from .demo import run_demo

        run_demo()
        return 0
    run(args)
    return 0
