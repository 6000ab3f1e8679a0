"""Command line: ``python -m workbench {study,demo,table1,table2,validate,figures,paper}``.

``study MODULE_OR_FILE:FUNCTION`` runs a study of any problem (a function returning a
``problems.Problem``; a shipped problem by its name); the paper commands run the paper's two
experiments. Results are cached under ``OUT/cache`` or ``--cache DIR`` (re-runs reuse them, an interrupted run
resumes); tables go to stdout and ``OUT``, progress to stderr. Paths are checked before
anything is computed; bad arguments exit with status 2 and one line on stderr, Ctrl-C with
status 130.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import importlib.util
import inspect
import json
import os
import pathlib
import re
import signal
import sys
import time
import warnings
from typing import Any

__all__ = ["main", "COMMANDS", "load_target"]

COMMANDS = ("study", "demo", "table1", "table2", "validate", "figures", "paper")
_PAPER = ("table1", "table2", "validate", "figures", "paper")
_HELP = {
    "study": "a study of any problem: bases x ranks, HJB feedbacks, closed loops, references, gaps",
    "demo": "build, linearize and simulate the shipped problems",
    "table1": "Table 1: value-function errors on the linear example (+ projection/solver split)",
    "table2": "Table 2: closed-loop costs on Burgers (+ LQR, uncontrolled, open-loop rows)",
    "validate": "gap of every Table 2 feedback to the open-loop optimum; flags bugs",
    "figures": "the paper's six figures and the error-split figure (PNG)",
    "paper": "all of the above and OUT/report.md",
}


class UsageError(Exception):
    """A bad argument: reported in one line, exit status 2."""


class _Terminated(BaseException):
    """SIGTERM, turned into an exception so the workers are stopped on the way out."""


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=pathlib.Path, default=None, help="output directory")
    p.add_argument("--json", type=pathlib.Path, default=None, metavar="PATH",
                   help="also write the result as JSON to PATH")
    p.add_argument("--cache", type=pathlib.Path, default=None, metavar="DIR",
                   help="cache directory (default OUT/cache); one directory shared by runs with "
                        "other --out or initial states reuses their cases")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="worker processes of the embedded Dask cluster (default: the cores; 1: no cluster)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the cases on an existing Dask cluster (e.g. tcp://host:8786)")
    p.add_argument("--no-progress", action="store_true", help="no progress on stderr")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m workbench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, metavar="{" + ",".join(COMMANDS) + "}")
    for name in COMMANDS:
        p = sub.add_parser(name, help=_HELP[name], description=_HELP[name])
        if name == "demo":
            continue
        if name == "study":
            p.add_argument("target", metavar="MODULE_OR_FILE:FUNCTION",
                           help="a function returning a problems.Problem (or a shipped problem's name)")
            p.add_argument("--initial-states", default=None, metavar="[MODULE_OR_FILE]:NAME",
                           help="a mapping of name -> state, or a function returning one (called with the "
                                "problem if it takes an argument); default: the problem's initial_states")
            p.add_argument("--methods", default=None, help="comma-separated basis methods (default: all)")
            p.add_argument("--ranks", default=None, help="comma-separated ranks (default: 1,2,3)")
            p.add_argument("--T", type=float, default=None, help="closed-loop horizon (default 5)")
            p.add_argument("--hold", type=float, default=None, help="zero-order hold of the feedbacks (default 0.05)")
            p.add_argument("--dt", type=float, default=None, help="output grid of the cost (default 0.01)")
            p.add_argument("--grid", default=None,
                           help="HJB nodes per axis: N for every rank, N1,N2,... per rank, or RANK:N,...")
            p.add_argument("--controls", default=None,
                           help="control set: COUNT values over the problem's bounds, or LO:HI:COUNT "
                                "(write --controls=-2:2:41 for a negative LO)")
            p.add_argument("--solver", default=None, metavar="{grid,polynomial}",
                           help="reduced HJB solver (default: grid)")
            p.add_argument("--minimizer", default=None, metavar="{set,exact}",
                           help="argmin of the Hamiltonian in the feedback (and the polynomial solver): over the "
                                "control set (default) or exact over its interval (control-affine problems)")
            p.add_argument("--degree", default=None,
                           help="polynomial solver's degree: N for every rank, N1,N2,... per rank, or "
                                "RANK:N[:INDEX_SET],... (default: workbench.settings.DEFAULT_POLYNOMIAL)")
            p.add_argument("--index-set", default=None, metavar="{total,hyperbolic}",
                           help="polynomial solver's index set for --degree N or N1,N2,... (default: total)")
            p.add_argument("--snapshot-integrator", default=None, metavar="{auto,euler,radau,bdf}",
                           help="integrator of the POD snapshot run (default: auto, explicit Euler where "
                                "it is stable at the snapshot step, Radau otherwise)")
            p.add_argument("--bt-shift", type=float, default=None,
                           help="shift of balanced truncation, the Gramians of A - shift I (default 0; an "
                                "unstable linearization needs one above its largest real eigenvalue)")
            p.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                           help="seconds per grid HJB solve before it stops as not converged (default "
                                "600, workbench.solvers.STUDY_TIME_LIMIT)")
            p.add_argument("--box-growth", type=int, default=None, metavar="N",
                           help="rounds of HJB box growth when a closed loop leaves the box "
                                "(default 2; 0: the box as built)")
            p.add_argument("--open-loop", default=None, metavar="{auto,collocation,shooting}",
                           help="formulation of the open-loop optimum (default: auto, collocation up to "
                                "n = 100 and single shooting above)")
        else:
            p.add_argument("--quick", action="store_true",
                           help="small HJB grids and a coarse hold (for tests; not for comparison with the paper)")
            p.add_argument("--solver", default="grid", metavar="{grid,polynomial}",
                           help="HJB solver of the tables (default: grid, the paper's; polynomial: l = 1, 2, 3, "
                                "4, 6, 8)")
            p.add_argument("--minimizer", default="set", metavar="{set,exact}",
                           help="argmin of the Hamiltonian in the tables' feedbacks (default: set, the paper's)")
            p.add_argument("--extended", action="store_true",
                           help="also the polynomial solver's columns at l = 6, 8 and the exact minimizer's rows "
                                "for every method (Table 2 shows Ricc's by default)")
        _common(p)
    return parser


# -- arguments --------------------------------------------------------------------------------
def _import_from(where: str, what: str) -> Any:
    path = pathlib.Path(where)
    if where.endswith(".py") or path.is_file():
        if not path.is_file():
            raise UsageError(f"{where}: no such file")
        name = f"_workbench_study_{abs(hash(str(path.resolve())))}"
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    else:
        try:
            module = importlib.import_module(where)
        except ModuleNotFoundError as exc:
            raise UsageError(f"{what} {where!r}: {exc} (pass a module on the path or a .py file)") from None
    return module


def load_target(target: str) -> tuple[Any, Any]:
    """``(problem, module)`` of ``MODULE_OR_FILE:FUNCTION`` (or a shipped problem's name).

    ``FUNCTION`` is called without arguments and must return a ``problems.Problem`` (a
    module-level ``Problem`` is used as it is).
    """
    import problems

    from .registry import PROBLEMS

    if ":" not in target:
        if target in PROBLEMS:
            return PROBLEMS[target](), None
        raise UsageError(f"{target!r}: pass MODULE_OR_FILE:FUNCTION (e.g. my_pde.py:make_problem) or one "
                         f"of the shipped problems {list(PROBLEMS.names)}")
    where, _, name = target.rpartition(":")
    if not where or not name:
        raise UsageError(f"{target!r}: pass MODULE_OR_FILE:FUNCTION with both parts (e.g. "
                         "my_pde.py:make_problem)")
    module = _import_from(where, "problem module")
    if not hasattr(module, name):
        raise UsageError(f"{where} has no attribute {name!r}")
    obj = getattr(module, name)
    problem = obj
    if callable(obj) and not isinstance(obj, problems.Problem):
        try:
            inspect.signature(obj).bind()
        except TypeError as exc:
            raise UsageError(f"{target}: the problem function must take no arguments ({exc})") from None
        problem = obj()
    if not isinstance(problem, problems.Problem):
        raise UsageError(f"{target} gave a {type(problem).__name__}, not a problems.Problem")
    return problem, module


def _load_states(spec: str, problem: Any, module: Any) -> dict:
    where, _, name = spec.rpartition(":")
    if not name:
        raise UsageError(f"--initial-states {spec!r}: pass [MODULE_OR_FILE]:NAME")
    if where:
        module = _import_from(where, "initial-states module")
    elif module is None:
        raise UsageError(f"--initial-states {spec!r}: name the module (MODULE_OR_FILE:NAME) for a shipped problem")
    if not hasattr(module, name):
        raise UsageError(f"--initial-states: {getattr(module, '__file__', module)} has no attribute {name!r}")
    obj = getattr(module, name)
    if callable(obj):
        takes = [q for q in inspect.signature(obj).parameters.values()
                 if q.default is q.empty and q.kind in (q.POSITIONAL_ONLY, q.POSITIONAL_OR_KEYWORD)]
        obj = obj(problem) if takes else obj()
    if not hasattr(obj, "items"):
        raise UsageError(f"--initial-states {spec}: expected a mapping of name -> state, got {type(obj).__name__}")
    return dict(obj)


def _ints(text: str | None, what: str) -> tuple | None:
    if text is None:
        return None
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise UsageError(f"--{what} {text!r}: pass comma-separated integers") from None


def _grid(text: str | None):
    if text is None:
        return None
    try:
        if ":" in text:
            return tuple((int(a), int(b)) for a, b in (item.split(":") for item in text.split(",")))
        values = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise UsageError(f"--grid {text!r}: pass N, N1,N2,... or RANK:N,RANK:N") from None
    return values[0] if len(values) == 1 else values


def _controls(text: str | None):
    if text is None:
        return None
    try:
        if ":" in text:
            lo, hi, count = text.split(":")
            return (float(lo), float(hi), int(count))
        return int(text)
    except ValueError:
        raise UsageError(f"--controls {text!r}: pass COUNT or LO:HI:COUNT") from None


def _degree(text: str | None, index_set: str | None, ranks: tuple):
    """``--degree`` (and ``--index-set``) as ``((rank, degree, index_set), ...)`` for ``ranks``."""
    if text is None:
        if index_set is not None:
            raise UsageError("--index-set goes with --degree N or N1,N2,...; pass --degree too")
        return None
    kind = index_set or "total"
    try:
        if ":" in text:
            if index_set is not None:
                raise UsageError("--index-set goes with --degree N or N1,N2,...; write RANK:N:INDEX_SET instead")
            out = []
            for item in text.split(","):
                parts = item.split(":")
                if len(parts) not in (2, 3):
                    raise ValueError(item)
                out.append((int(parts[0]), int(parts[1])) + ((parts[2],) if len(parts) == 3 else ()))
            return tuple(out)
        values = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise UsageError(f"--degree {text!r}: pass N, N1,N2,... or RANK:N[:INDEX_SET],...") from None
    if len(values) == 1:
        values = values * len(ranks)
    if len(values) != len(ranks):
        raise UsageError(f"--degree {text!r}: pass one degree for all ranks or one per rank ({len(ranks)} for "
                         f"ranks {list(ranks)})")
    return tuple((r, d, kind) for r, d in zip(ranks, values))


def _hjb_table(args: argparse.Namespace, ranks: tuple, grid: Any, polynomial: tuple | None) -> dict:
    """The study's ``{rank: GridHJB | PolynomialHJB}`` from --solver, --minimizer, --grid,
    --degree and --time-limit (each refused where the solver does not use it)."""
    from .settings import hjb_table

    solver, minimizer = args.solver or "grid", args.minimizer or "set"
    settings = None
    if getattr(args, "time_limit", None) is not None:
        if solver != "grid":
            raise UsageError("--time-limit bounds the grid solver; the polynomial solver is bounded by "
                             "its iterations: pass --solver grid or drop --time-limit")
        from .solvers import QUIET_GRID

        settings = QUIET_GRID.replace(time_limit=args.time_limit)
    if solver == "grid" and polynomial is not None:
        raise UsageError("--degree is the polynomial solver's; pass --solver polynomial or drop --degree")
    if solver == "polynomial" and grid is not None:
        raise UsageError("--grid is the grid solver's nodes per axis; pass --solver grid or drop --grid")
    if grid is not None and not isinstance(grid, tuple):
        grid = tuple((r, grid) for r in ranks)
    elif grid is not None and grid and not isinstance(grid[0], tuple):
        if len(grid) != len(ranks):
            raise UsageError(f"--grid: pass one count for all ranks, one per rank ({len(ranks)} for "
                             f"ranks {list(ranks)}), or RANK:N,...")
        grid = tuple(zip(ranks, grid))
    return dict(hjb_table(ranks, solver, grid=grid, polynomial=polynomial, minimizer=minimizer,
                          settings=settings))


def _jobs(args: argparse.Namespace) -> Any:
    """``study``'s ``jobs``: --jobs N, or the --scheduler address (not both)."""
    if args.scheduler is not None and args.jobs is not None:
        raise UsageError("--jobs sets the embedded cluster's processes; with --scheduler the cluster's "
                         "own workers run the cases: pass one of them")
    return args.scheduler if args.scheduler is not None else args.jobs


def _check_dir(flag: str, path: pathlib.Path) -> None:
    if path.exists() and not path.is_dir():
        raise UsageError(f"{flag} {path}: is a file, not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{flag} {path}: cannot create the directory ({exc.strerror})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {path}: the directory is not writable")


def _check_paths(out: pathlib.Path, json_path: pathlib.Path | None,
                 cache: pathlib.Path | None = None) -> None:
    """One-line errors for an unusable --out, --cache or --json, before anything runs."""
    _check_dir("--out", out)
    if cache is not None:
        _check_dir("--cache", cache)
    if json_path is None:
        return
    if json_path.is_dir():
        raise UsageError(f"--json {json_path}: is a directory; pass a file path")
    parent = json_path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--json {json_path}: cannot create {parent} ({exc.strerror})") from None
    if (json_path.exists() and not os.access(json_path, os.W_OK)) or not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"--json {json_path}: not writable")


class _usage:
    """Turn ValueError / TypeError of argument checks into a one-line UsageError."""

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if kind is not None and issubclass(kind, (ValueError, TypeError)):
            raise UsageError(str(exc)) from None
        return False


def _write_json(path: pathlib.Path, doc) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    from problems import replace_text

    replace_text(path, json.dumps(doc, indent=1, allow_nan=True))


def _write_text(path: pathlib.Path, text: str) -> None:
    from problems import replace_text

    replace_text(path, text)


class _OutputError(Exception):
    """Some outputs could not be written (the message lists them); exit status 1."""


def _try_write(what: str, path: pathlib.Path, write, progress, failed: list | None = None) -> bool:
    """Run ``write``; on an OSError (a full disk, permissions) or a refused path say so on
    stderr (also without progress) and append it to ``failed`` (the command then exits 1)."""
    try:
        write()
        return True
    except (OSError, ValueError) as exc:
        text = f"could not write {what} {path}: {getattr(exc, 'strerror', None) or exc}"
        print(f"[output] {text}", file=sys.stderr, flush=True)
        if failed is not None:
            failed.append(text)
        return False


def _check_written(failed: list, out: pathlib.Path, cache: pathlib.Path) -> None:
    if failed:
        raise _OutputError(
            f"{len(failed)} output(s) could not be written ({'; '.join(failed)}); the files "
            f"already in {out} are unchanged (writes are atomic) and the finished cases are in "
            f"the cache {cache} if it could be written: free space and run the same "
            "command again")


def _cache_dir(args, out: pathlib.Path) -> pathlib.Path:
    """``--cache``, or ``OUT/cache``."""
    return args.cache if getattr(args, "cache", None) is not None else out / "cache"


def _open_cache(directory: pathlib.Path, progress):
    from .cache import Cache, CacheWarning

    cache = Cache(directory)
    with warnings.catch_warnings():
        warnings.simplefilter("always", CacheWarning)
        scan = cache.scan()
    progress(f"[cache] {cache.directory}: {len(scan['valid'])} entries of this code version, "
             f"{len(scan['stale'])} of other versions (ignored), {len(scan['corrupt'])} corrupt and "
             f"{len(scan['foreign'])} foreign files (reported, ignored)")
    return cache


# -- commands ---------------------------------------------------------------------------------
def run_study(args: argparse.Namespace, *, stdout=None) -> dict:
    """Execute ``study``; returns its JSON document."""
    from .figures import study_figures
    from .report import study_markdown, write_study_report
    from .studies import StudySettings, study
    from .sweep import Progress

    stdout = stdout or sys.stdout
    problem, module = load_target(args.target)
    jobs = _jobs(args)
    states = _load_states(args.initial_states, problem, module) if args.initial_states else None
    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip()) if args.methods else None
    ranks, grid, controls = _ints(args.ranks, "ranks"), _grid(args.grid), _controls(args.controls)
    ranks = ranks or StudySettings().reduction.ranks
    polynomial = _degree(args.degree, args.index_set, ranks)
    out = args.out or pathlib.Path("results") / f"study-{problem.name}"
    _check_paths(out, args.json, args.cache)
    progress = Progress(not args.no_progress)
    with _usage():
        table = _hjb_table(args, ranks, grid, polynomial)
        choices = dict(methods=methods, ranks=ranks, T=args.T, hjb=table, controls=controls)
        from .openloop import OpenLoopSettings

        reduction = StudySettings().reduction
        if args.snapshot_integrator is not None:
            reduction = dataclasses.replace(reduction, snapshot_integrator=args.snapshot_integrator)
        if args.bt_shift is not None:
            reduction = dataclasses.replace(reduction, bt_shift=args.bt_shift)
        if args.box_growth is not None:
            reduction = dataclasses.replace(reduction, box_growth=args.box_growth)
        base = StudySettings(**{k: v for k, v in (("hold", args.hold), ("dt", args.dt)) if v is not None},
                             reduction=reduction,
                             open_loop=OpenLoopSettings(formulation=args.open_loop or "auto",
                                                        starts=("lqr",)))
        # the checks of study() run before its sweep: the dry run raises what a real one would
        study(problem, states, **choices, settings=base, cache=None, jobs=jobs, progress=progress,
              dry_run=True)
    cache = _open_cache(_cache_dir(args, out), progress)
    result = study(problem, states, **choices, settings=base, cache=cache, jobs=jobs,
                   progress=progress)
    doc = result.to_json()
    failed: list[str] = []
    _try_write("the JSON", out / "study.json", lambda: _write_json(out / "study.json", doc), progress,
               failed)
    if args.json is not None:
        _try_write("the JSON", args.json, lambda: _write_json(args.json, doc), progress, failed)
    figures: list = []
    _try_write("the figures", out / "figures",
               lambda: figures.extend(study_figures(result, out=out / "figures")), progress, failed)
    command = getattr(args, "command_line", "") or "python -m workbench study"
    _try_write("the report", out / "report.md",
               lambda: write_study_report(result, out, figures=figures, command=command), progress,
               failed)
    print(study_markdown(result), file=stdout)
    _check_written(failed, out, _cache_dir(args, out))
    progress(f"[study] report: {out / 'report.md'} ({result.seconds:.0f} s)")
    if result.failures:
        from .sweep import SweepError

        raise SweepError(f"{len(result.failures)} case(s) failed, the report and JSON hold the "
                         f"others ({out / 'report.md'}): "
                         + "; ".join(f"{name}: {error}" for name, error in result.failures))
    return doc


def run(args: argparse.Namespace, *, stdout=None) -> dict:
    """Execute a parsed paper command; returns the JSON documents it produced."""
    from .paper import (beside, paper_scheme, run_experiments, table1_json, table1_settings, table2_json,
                        table2_settings)
    from .paper.figures import make_figures
    from .paper.report import (summary_markdown, table1_markdown, table2_markdown, validation_markdown,
                               write_report)
    from .sweep import Progress
    from .validation import combine

    stdout = stdout or sys.stdout
    with _usage():
        s1 = table1_settings(args.quick, solver=args.solver, minimizer=args.minimizer)
        s2 = table2_settings(args.quick, solver=args.solver, minimizer=args.minimizer)
    out = args.out or pathlib.Path("results/quick" if args.quick else "results")
    _check_paths(out, args.json, args.cache)
    progress = Progress(not args.no_progress)
    cache = _open_cache(_cache_dir(args, out), progress)
    cmd = args.command
    docs: dict = {}
    timings: dict = {}
    v = None
    start = time.perf_counter()
    want1 = cmd in ("table1", "figures", "paper")
    want2 = cmd in ("table2", "validate", "figures", "paper")
    # report column only; the paper's scheme is a grid scheme
    variants = (paper_scheme(s1),) if cmd == "paper" and s1.reduction.solver == "grid" else ()
    extra1, extra2 = beside(s1 if cmd in ("table1", "paper") else None,
                            s2 if cmd in ("table2", "validate", "paper") else None, extended=args.extended,
                            quick=args.quick)
    ran = run_experiments(s1 if want1 else None, s2 if want2 else None, variants=variants,
                          table1_extra=extra1, table2_extra=extra2, name=cmd, cache=cache, jobs=args.jobs,
                          scheduler=args.scheduler, progress=progress)
    t1, t2 = ran.table1, ran.table2
    x1, x2 = ran.table1_extra, ran.table2_extra
    variant = ran.variants[0] if ran.variants else None
    timings["sweep"] = time.perf_counter() - start
    failed: list[str] = []
    write = lambda name, doc: _try_write("the JSON", out / name, lambda: _write_json(out / name, doc), progress,  # noqa: E731
                                         failed)
    if t1 is not None:
        docs["table1"] = table1_json(t1, x1)
        write("table1.json", docs["table1"])
        if cmd == "table1":
            print(table1_markdown(t1, extra=x1), file=stdout)
    if t2 is not None:
        docs["table2"] = table2_json(t2, x2)
        write("table2.json", docs["table2"])
        if cmd == "table2":
            print(table2_markdown(t2, x2), file=stdout)
    if cmd in ("validate", "paper"):
        v = combine(t2.gaps, *(e.gaps for e in x2))
        docs["validation"] = v.to_json({"rtol": s2.validation_rtol, "intervals": s2.intervals, "hold": s2.hold})
        write("validation.json", docs["validation"])
        if cmd == "validate":
            print(validation_markdown(v, t2), file=stdout)
        for g in v.bugs:
            progress(f"[validate] {g.message}")
    figures: list = []
    if cmd in ("figures", "paper"):
        t = time.perf_counter()
        _try_write("the figures", out / "figures",
                   lambda: figures.extend(make_figures(t1, t2, out=out / "figures")), progress, failed)
        timings["figures"] = time.perf_counter() - t
        progress(f"[figures] {len(figures)} PNG files in {out / 'figures'} ({timings['figures']:.1f} s)")
        if cmd == "figures":
            print("\n".join(str(f) for f in figures), file=stdout)
    if cmd == "paper":
        timings["total"] = time.perf_counter() - start
        if variant is not None:
            docs["table1_paper_scheme"] = table1_json(variant)
            write("table1_paper_scheme.json", docs["table1_paper_scheme"])
        path = out / "report.md"
        command = getattr(args, "command_line", "")
        _try_write("the report", path, lambda: write_report(out, t1=t1, t2=t2, v=v, variant=variant,
                                                            figures=figures, timings=timings, quick=args.quick,
                                                            extra1=x1, extra2=x2, command=command),
                   progress, failed)
        _try_write("the summary", out / "summary.md",
                   lambda: _write_text(out / "summary.md", summary_markdown(t1, t2, x1, x2)), progress,
                   failed)
        print(table1_markdown(t1, variant, x1), file=stdout)
        print(file=stdout)
        print(table2_markdown(t2, x2), file=stdout)
        print(file=stdout)
        print(validation_markdown(v, t2), file=stdout)
        progress(f"[paper] report: {path} (total {timings['total']:.0f} s)")
    if args.json is not None:
        single = {"table1": "table1", "table2": "table2", "validate": "validation"}
        doc = docs[single[cmd]] if cmd in single else [
            docs[k] for k in ("table1", "table2", "validation") if k in docs]
        _try_write("the JSON", args.json, lambda: _write_json(args.json, doc), progress, failed)
    _check_written(failed, out, _cache_dir(args, out))
    return docs


def _one_line_warnings(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"{category.__name__}: {message}", file=file or sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m workbench``; returns the exit status."""
    args = _parser().parse_args(argv)
    args.command_line = "python -m workbench " + " ".join(sys.argv[1:] if argv is None else argv)
    if args.command == "demo":
        from .demo import run_demo

        run_demo()
        return 0
    from .sweep import SweepError

    def terminate(signum, frame):
        raise _Terminated()

    previous = signal.signal(signal.SIGTERM, terminate)
    warnings.showwarning = _one_line_warnings
    try:
        if args.jobs is not None and args.jobs < 1:
            raise UsageError(f"--jobs {args.jobs}: pass N >= 1 worker processes")
        if args.scheduler is not None and not re.fullmatch(r"([a-z]+://)?[^\s:/]+:\d+/?", args.scheduler):
            raise UsageError(f"--scheduler {args.scheduler!r}: pass the Dask scheduler's address "
                             "HOST:PORT (e.g. tcp://127.0.0.1:8786)")
        if args.jobs is not None and args.scheduler is not None:
            raise UsageError("--jobs sets the embedded cluster's processes; with --scheduler the existing "
                             "cluster's workers run the cases, pass one of them")
        if args.command == "study":
            run_study(args)
        else:
            run(args)
        return 0
    except UsageError as exc:
        print(f"python -m workbench {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except (SweepError, _OutputError) as exc:
        print(f"python -m workbench {args.command}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"python -m workbench {args.command}: interrupted; finished cases are cached, run the same "
              "command again to resume", file=sys.stderr)
        return 130
    except _Terminated:
        print(f"python -m workbench {args.command}: terminated; finished cases are cached, run the same "
              "command again to resume", file=sys.stderr)
        return 143
    finally:
        signal.signal(signal.SIGTERM, previous)
