"""Run a list of cases through the cache, on Dask.

Each case is a frozen dataclass (:mod:`workbench.cases`) and ``runner(case)`` a pure
module-level function returning ``(numbers, arrays)``. Cases already in the cache are
loaded; the others run on Dask workers: an embedded ``distributed.LocalCluster`` (one
process per core by default, one task at a time per process, the numba threads of the HJB
kernels shared out among the processes) or an existing cluster (``scheduler=ADDRESS``).
Workers *return* their results; this process alone writes the cache, as each case finishes,
so an interrupted sweep resumes with exactly the cases that had not finished and the workers
need no shared filesystem. ``jobs=1`` (or a single case to run) runs in this process.

Interruption: Ctrl-C (``KeyboardInterrupt``) stops the sweep at once: the embedded
cluster's worker processes are killed and the interrupt is re-raised (the command line
turns it into one line). The worker processes ignore SIGINT themselves (so a terminal's
Ctrl-C reaches only this process), and exit on their own when this process dies.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TextIO

from problems.container import one_blas_thread

from .cache import Cache, CachedResult
from .settings import as_dict

__all__ = ["Progress", "run_cases", "default_jobs", "check_jobs", "SweepError", "SweepWarning"]


class SweepError(RuntimeError):
    """One or more cases of a sweep failed (the others are cached)."""


class SweepWarning(UserWarning):
    """A sweep setting was adjusted (more jobs than cores or cases) or a cache entry could
    not be written (the results are kept in memory)."""


def default_jobs() -> int:
    """Worker processes by default: the cores available to this process."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not on Linux
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class Progress:
    """Progress on a stream: a line per finished case, or a bar on a terminal.

    Attributes
    ----------
    enabled : bool
    stream : text stream, optional
        Default ``sys.stderr`` (looked up when printing).
    bar : bool, optional
        Redraw one status line instead of printing a line per case; default: when the
        stream is a terminal.
    """

    enabled: bool = True
    stream: TextIO | None = None
    bar: bool | None = None

    def _out(self) -> TextIO:
        return self.stream or sys.stderr

    def use_bar(self) -> bool:
        """True if progress is drawn as a bar."""
        if self.bar is not None:
            return self.bar
        isatty = getattr(self._out(), "isatty", None)
        return bool(isatty and isatty())

    def __call__(self, message: str) -> None:
        """Print one line (over a bar, which the next case redraws)."""
        if self.enabled:
            prefix = "\r\033[K" if self.use_bar() else ""
            print(prefix + message, file=self._out(), flush=True)

    def case(self, name: str, done: int, total: int, label: str, seconds: float, elapsed: float,
             *, last: bool) -> None:
        """Report a finished case: a line, or the redrawn bar."""
        if not self.enabled:
            return
        if not self.use_bar():
            self(f"[{name}] {done}/{total} {label}: done in {seconds:.1f} s, elapsed {elapsed:.1f} s")
            return
        width = 30
        full = int(round(width * done / max(total, 1)))
        line = (f"\r[{name}] |{'#' * full}{'.' * (width - full)}| {done}/{total} "
                f"{elapsed:.0f} s  {label[:30]:<30}")
        print(line, end="\n" if last else "", file=self._out(), flush=True)


def _label(case: Any) -> str:
    red = getattr(case, "reduction", None)
    if red is not None:
        label = f"{red.method} l={red.rank}"
        for name, default in (("solver", "grid"), ("minimizer", "set")):
            value = getattr(red, name, default)
            label += f" {value}" if value != default else ""
        return label
    parts = [getattr(case, k) for k in ("method", "baseline") if hasattr(case, k)]
    if hasattr(case, "rank"):
        parts.append(f"l={case.rank}")
    if hasattr(case, "initial_state"):
        parts.append(case.initial_state)
    return " ".join(str(p) for p in parts) or type(case).__name__


#: Seconds between two progress lines of one running case's solvers (HJB iterations,
#: shooting iterations) in a sweep with progress on; the solvers' own pace is 2 s.
CASE_PROGRESS_EVERY = 30.0
#: How the solvers' progress lines start (:func:`hjb.solve`, :func:`hjb.solve_polynomial`,
#: single shooting): these are paced, every other line of a case passes at once.
_PROGRESS_LINES = ("hjb.solve", "shooting:")


class _CaseLines:
    """``sys.stderr`` while a case runs: the lines the case's thread writes get its label,
    and its solvers' progress lines pass at most one per ``every`` seconds (the first
    ``every`` seconds after the case started: short cases print none); the writes of
    other threads (the worker's own) go to ``stream`` unchanged."""

    def __init__(self, stream: TextIO, label: str, every: float) -> None:
        self.stream, self.label, self.every = stream, label, every
        self.thread = threading.get_ident()
        self.pending, self.last = "", time.perf_counter()  # the first after `every` seconds

    def write(self, text: str) -> int:
        if threading.get_ident() != self.thread:
            return self.stream.write(text)
        self.pending += text
        *lines, self.pending = self.pending.split("\n")
        for line in lines:
            now = time.perf_counter()
            if line.startswith(_PROGRESS_LINES):
                if now - self.last < self.every:
                    continue
                self.last = now
            self.stream.write(f"{self.label}: {line}\n")
        return len(text)

    def flush(self) -> None:
        self.stream.flush()

    def __getattr__(self, name: str) -> Any:  # isatty, fileno, encoding, ...
        return getattr(self.stream, name)


def _work(runner: Callable, case: Any, threads: int,
          label: str | None = None) -> list[tuple[dict, dict, float]]:
    """A task on a worker: per case its numbers (with the wall time), arrays, seconds
    (``threads``: numba threads for the task, 0 to leave them). A task is one case, or a
    tuple of cases that share a solve, for which ``runner`` returns a list of results
    (each gets the task's wall time). ``label``: the lines the task writes to stderr get
    it (:class:`_CaseLines`); None leaves stderr alone."""
    if threads > 0:  # numba's thread count is per calling thread: set it in the task's thread
        import numba

        numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    start = time.perf_counter()
    writer = None if label is None else _CaseLines(sys.stderr, label, CASE_PROGRESS_EVERY)
    lines = contextlib.nullcontext() if writer is None else contextlib.redirect_stderr(writer)
    try:
        # one BLAS thread while a case runs, wherever it runs: the cases are small dense
        # problems, several side by side, and a case's numbers then do not depend on where it
        # ran (a multithreaded BLAS changes the last bits of a sum)
        with one_blas_thread(), lines:
            out = runner(case)
    finally:
        if writer is not None and writer.pending:  # a last line without its newline
            writer.stream.write(f"{label}: {writer.pending}\n")
    seconds = time.perf_counter() - start
    pairs = out if isinstance(case, tuple) else [out]
    if len(pairs) != (len(case) if isinstance(case, tuple) else 1):
        raise RuntimeError(f"the runner returned {len(pairs)} results for {len(case)} shared cases")
    return [(dict(numbers, seconds=seconds), arrays, seconds) for numbers, arrays in pairs]


def _tasks(cases: Sequence[Any], todo: list[int], share: Callable[[Any], Any] | None) -> list[list[int]]:
    """The cases to run grouped by ``share(case)`` (None: alone), in the order of their first
    case."""
    groups: dict[Any, list[int]] = {}
    tasks: list[list[int]] = []
    for i in todo:
        key = share(cases[i]) if share is not None else None
        if key is None:
            tasks.append([i])
        elif key in groups:
            groups[key].append(i)
        else:
            groups[key] = [i]
            tasks.append(groups[key])
    return tasks


def _in_spawned_import() -> bool:
    """True while a spawned worker process re-imports the parent's main script."""
    main = sys.modules.get("__main__")
    return getattr(main, "__name__", "") == "__mp_main__"


_GUARD = ("a script that runs a sweep on worker processes needs its code under "
          "'if __name__ == \"__main__\":' (the workers re-import the script), or jobs=1")


@contextlib.contextmanager
def _quiet_dask():
    names = ("distributed", "tornado", "asyncio")
    old = {n: logging.getLogger(n).level for n in names}
    for n in names:
        logging.getLogger(n).setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for n, level in old.items():
            logging.getLogger(n).setLevel(level)


def _kill(pids: Sequence[int]) -> None:
    """SIGKILL the worker processes this sweep started (by id) and reap them."""
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    for pid in pids:
        try:
            os.waitpid(pid, 0)
        except ChildProcessError:  # already reaped (by the nanny's watcher thread)
            pass


@contextlib.contextmanager
def _dask_client(workers: int, threads: int, scheduler: Any):
    """A ``distributed.Client``: of an existing cluster, or of an embedded LocalCluster
    whose worker processes ignore SIGINT and are killed on any exception."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler is not None:
        if isinstance(scheduler, Client):
            yield scheduler, []
            return
        try:
            client = Client(scheduler, timeout="30s")
        except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, or a bad address (ValueError)
            raise SweepError(f"cannot reach the Dask scheduler at {scheduler} ({type(exc).__name__}: "
                             f"{exc})") from None
        try:
            yield client, []
        finally:
            with _quiet_dask():
                client.close(timeout=2)
        return
    # One BLAS thread and ``threads`` OpenMP threads (numba's kernels, Ipopt's MUMPS) per
    # worker: the workers share the cores, and idle OpenMP pools spin.
    env = {"OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", "1"),
           "MKL_NUM_THREADS": os.environ.get("MKL_NUM_THREADS", "1"),
           "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", str(threads))}
    # Not Dask's MALLOC_TRIM_THRESHOLD_=65536 for the workers: setting any malloc threshold
    # turns off glibc's dynamic mmap threshold, so every array above 128 KiB is a fresh
    # mmap whose pages fault in on first touch (the paper run: 20 million page faults, a
    # third of its CPU time in the kernel; benchmarks/README.md).
    config = {"distributed.scheduler.allowed-failures": 1,
              "distributed.worker.profile.enabled": False,  # no stack sampling of the cases
              "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
              # the event-loop ticks (every 20 ms in each of the scheduler, nannies, workers
              # and client) and the 0.5 s system monitor cost a worker ~1 s of CPU a minute
              # beside the cases (an idle 2-worker cluster: 2.3 s per 30 s, 0.5 s with these)
              "distributed.admin.tick.interval": "1s",
              "distributed.admin.system-monitor.interval": "2s"}
    with dask.config.set(config), _quiet_dask():
        # Ignored signals stay ignored across exec: the spawned workers inherit SIG_IGN for
        # SIGINT, so a terminal's Ctrl-C interrupts only this process.
        main_thread = threading.current_thread() is threading.main_thread()
        old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main_thread else None
        try:
            try:
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=logging.CRITICAL, env=env)
            except Exception as exc:
                main = sys.modules.get("__main__")
                hint = f"; {_GUARD}" if getattr(main, "__file__", None) else ""
                raise SweepError(f"the Dask worker processes did not start ({type(exc).__name__}: "
                                 f"{exc}){hint}") from None
        finally:
            if main_thread:
                signal.signal(signal.SIGINT, old)
        pids = [w.process.pid for w in cluster.workers.values() if getattr(w, "process", None)]
        client = Client(cluster)
        try:
            yield client, pids
        except BaseException:
            for nanny in cluster.workers.values():  # no restarts of the workers killed next
                with contextlib.suppress(Exception):
                    nanny.close_gracefully(reason="workbench-interrupted")
            _kill(pids)
            with contextlib.suppress(Exception):
                client.close(timeout=1)
            with contextlib.suppress(Exception):
                cluster.close(timeout=1)
            raise
        else:  # the results are in: a slow shutdown must not lose them
            try:
                client.close(timeout=10)
                cluster.close(timeout=10)
            except Exception:  # noqa: BLE001 - e.g. a timeout on a loaded machine
                _kill(pids)
                with contextlib.suppress(Exception):
                    cluster.close(timeout=1)


def check_cache(cache: Any) -> None:
    """``TypeError`` unless ``cache`` is a :class:`workbench.Cache` or None."""
    if cache is not None and not isinstance(cache, Cache):
        hint = f"; pass workbench.Cache({cache!r})" if isinstance(cache, (str, os.PathLike)) else ""
        raise TypeError(f"cache must be a workbench.Cache or None, got {type(cache).__name__} "
                        f"{cache!r:.60}{hint}")


def check_jobs(jobs: int | None, scheduler: Any) -> None:
    """``ValueError`` for a ``jobs`` that is not a positive int, or given with a scheduler."""
    if scheduler is not None and jobs is not None:
        raise ValueError(f"jobs={jobs} sets the embedded cluster's processes; with "
                         "scheduler= the existing cluster's workers run the cases, pass one of them")
    if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1):
        raise ValueError(f"jobs={jobs!r} must be a positive int (worker processes)")


def _plan(jobs: int | None, todo: int, scheduler: Any) -> int:
    """Worker processes for ``todo`` cases (1: run here; 0: the given cluster), warning
    about jobs beyond the cores."""
    check_jobs(jobs, scheduler)
    cores = default_jobs()
    if scheduler is not None:
        return 0
    if jobs is None:
        return max(1, min(cores, todo))
    if jobs > cores:
        warnings.warn(f"jobs={jobs} exceeds the {cores} available cores; the processes will "
                      f"share them (at most {min(jobs, todo)} start, one per case to run)",
                      SweepWarning, stacklevel=3)
    return max(1, min(jobs, todo))


def run_cases(
    name: str,
    cases: Sequence[Any],
    runner: Callable[[Any], tuple[dict, dict]],
    *,
    cache: Cache | None = None,
    jobs: int | None = None,
    scheduler: Any = None,
    progress: Progress | bool = True,
    failed: Callable[[Any, str], dict] | None = None,
    share: Callable[[Any], Any] | None = None,
) -> list[CachedResult]:
    """Results of ``runner(case)`` for every case, from the cache where possible.

    Parameters
    ----------
    name : str
        Sweep name for the progress lines.
    cases : sequence of frozen dataclasses
    runner : callable
        Module-level function ``case -> (numbers: dict, arrays: dict)`` (picklable).
    cache : Cache, optional
        Load and store results (default: none).
    jobs : int, optional
        Worker processes of the embedded LocalCluster; default :func:`default_jobs`,
        capped at the number of cases to run. ``jobs=1`` runs in this process.
    scheduler : str or distributed.Client, optional
        Address of an existing Dask scheduler (or a client of it) instead.
    progress : Progress or bool
        Per finished case on stderr (``False`` silences it); with it, what a running case
        writes to stderr appears with the case's label, its solvers' progress lines at most
        one per :data:`CASE_PROGRESS_EVERY` seconds.
    failed : callable ``(case, error text) -> numbers``, optional
        Partial results: a case that raised gets these numbers (and no arrays, not cached)
        and the sweep warns (``SweepWarning``) instead of raising, unless every case failed.
    share : callable ``case -> key or None``, optional
        Cases to run with the same (not None) key run as one task: ``runner`` gets the
        tuple of them and returns a list of results (e.g. :func:`workbench.cases.solve_key`:
        the set and exact rows of one HJB solve). Each is still cached on its own.

    Returns
    -------
    list of CachedResult
        In the order of ``cases``; ``cached`` tells which were reused.

    Raises
    ------
    SweepError
        After all other cases finished (and were cached), if any case raised (with
        ``failed``: if every case to run raised).
    KeyboardInterrupt
        On Ctrl-C, after stopping the workers (finished cases are cached).
    """
    check_cache(cache)
    report = progress if isinstance(progress, Progress) else Progress(bool(progress))
    if _in_spawned_import():
        raise RuntimeError(f"run_cases was called while a worker process imported the main script: {_GUARD}")
    t0 = time.perf_counter()
    results: list[CachedResult | None] = [None] * len(cases)
    todo = []
    for i, case in enumerate(cases):
        hit = cache.load(as_dict(case)) if cache is not None else None
        if hit is not None:
            results[i] = hit
        else:
            todo.append(i)
    n = len(cases)
    workers = _plan(jobs, len(todo), scheduler)
    where = ("this process" if workers == 1 else f"{workers} Dask worker processes" if workers
             else f"the Dask cluster at {getattr(scheduler, 'scheduler', scheduler)}")
    report(f"[{name}] {n - len(todo)} of {n} cases from the cache, {len(todo)} to run"
           + (f" on {where}" if todo else ""))
    failures: list[str] = []
    failed_at: dict[int, str] = {}
    unwritten: list[str] = []
    write_error: list[str] = []
    done = n - len(todo)

    def finish(i: int, numbers: dict, arrays: dict, seconds: float) -> None:
        nonlocal done
        done += 1
        settings = as_dict(cases[i])
        key = ""
        if cache is not None:
            key = cache.key(settings)
            try:
                cache.store(settings, numbers, arrays)
            except OSError as exc:
                unwritten.append(f"{_label(cases[i])} ({key[:12]})")
                write_error[:] = [f"{type(exc).__name__}: {exc}"]
        results[i] = CachedResult(numbers=numbers, arrays=arrays, cached=False, key=key)
        label = _label(cases[i]) + (" (same solve)" if numbers.get("hjb_reused") else "")
        report.case(name, done, n, label, seconds, time.perf_counter() - t0, last=done == n)

    def fail(i: int, exc: BaseException) -> None:
        nonlocal done
        done += 1
        text = f"{type(exc).__name__}: {exc}"
        if type(exc).__name__ == "KilledWorker":
            text = ("its worker process died (killed by the system, e.g. out of memory: the case "
                    "needs more memory than a worker has)")
        failures.append(f"{_label(cases[i])}: {text}")
        failed_at[i] = text
        report(f"[{name}] {_label(cases[i])} FAILED: {text}")

    threads = max(1, default_jobs() // workers) if workers else 0  # 0: the cluster's own setting
    tasks = _tasks(cases, todo, share)

    def task_of(group: list[int]) -> Any:
        return cases[group[0]] if len(group) == 1 else tuple(cases[i] for i in group)

    def label_of(group: list[int]) -> str | None:
        return f"[{name}] {' + '.join(_label(cases[i]) for i in group)}" if report.enabled else None

    def finish_all(group: list[int], outs: list) -> None:
        for i, out in zip(group, outs):
            finish(i, *out)

    if todo and workers == 1:
        for group in tasks:
            try:
                outs = _work(runner, task_of(group), default_jobs(), label_of(group))
            except Exception as exc:  # noqa: BLE001 - reported, re-raised below
                for i in group:
                    fail(i, exc)
            else:
                finish_all(group, outs)
    elif todo:
        from distributed import as_completed

        with _dask_client(workers, threads, scheduler) as (client, _pids):
            futures = {}
            for rank, group in enumerate(tasks):  # submitted first, run first
                fut = client.submit(_work, runner, task_of(group), threads, label_of(group),
                                    pure=False, priority=len(tasks) - rank)
                futures[fut] = group
            try:
                for fut in as_completed(list(futures)):
                    group = futures[fut]
                    if fut.status == "finished":
                        finish_all(group, fut.result())
                    else:
                        for i in group:
                            fail(i, fut.exception())
            except BaseException:
                with _quiet_dask(), contextlib.suppress(Exception):
                    client.cancel(list(futures), force=True)
                raise
    if unwritten:
        warnings.warn(f"[{name}] {len(unwritten)} cache entries could not be written "
                      f"({write_error[0]}); their results are kept for this run only: "
                      f"{', '.join(unwritten)}", SweepWarning, stacklevel=2)
    if failures and (failed is None or len(failed_at) == len(todo)):
        raise SweepError(f"{len(failures)} of {n} {name} cases failed (the others are cached): "
                         + "; ".join(failures))
    if failures:
        for i, text in failed_at.items():
            results[i] = CachedResult(numbers=dict(failed(cases[i], text), failed=text),
                                      arrays={}, cached=False, key="")
        warnings.warn(f"[{name}] {len(failures)} of {n} cases failed, their rows are NaN (the "
                      f"others are cached): " + "; ".join(failures), SweepWarning, stacklevel=2)
    return results  # type: ignore[return-value]
