"""Run a list of cases through the cache, in parallel worker processes.

Each case is a frozen settings dataclass (:mod:`workbench.settings`) and ``runner(case)``
a pure module-level function returning ``(numbers, arrays)``. Cases already in the cache
are loaded; the others run in a ``spawn`` process pool (CasADi objects are not picklable,
so every worker rebuilds its problem from the case) and each worker stores its result in
the cache as soon as it is done. An interrupted sweep therefore resumes with exactly the
cases that had not finished.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TextIO

from .cache import Cache, CachedResult
from .settings import as_dict

__all__ = ["Progress", "run_cases", "default_jobs", "SweepError"]


class SweepError(RuntimeError):
    """One or more cases of a sweep failed (the others are cached)."""


def default_jobs() -> int:
    """Worker processes by default: the cores available to this process."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not on Linux
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class Progress:
    """Progress lines ``[name] i/n label: what (x s), elapsed y s`` on a stream.

    Attributes
    ----------
    enabled : bool
    stream : text stream, optional
        Default ``sys.stderr`` (looked up when printing).
    """

    enabled: bool = True
    stream: TextIO | None = None

    def __call__(self, message: str) -> None:
        if self.enabled:
            print(message, file=self.stream or sys.stderr, flush=True)


def _label(case: Any) -> str:
    parts = [getattr(case, k) for k in ("method", "baseline") if hasattr(case, k)]
    if hasattr(case, "rank"):
        parts.append(f"l={case.rank}")
    if hasattr(case, "initial_state"):
        parts.append(case.initial_state)
    return " ".join(str(p) for p in parts) or type(case).__name__


def _init_worker(threads: int) -> None:
    # Share the cores among the workers: numba's parallel kernels (hjb) get ``threads`` each.
    # (BLAS threads are set by the environment the workers inherit; ``python -m workbench``
    # sets OPENBLAS_NUM_THREADS=1 unless the user chose otherwise.)
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a dependency of hjb
        return
    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))


def _work(runner: Callable, case: Any, cache: Cache) -> tuple[dict, dict, float]:
    start = time.perf_counter()
    numbers, arrays = runner(case)
    seconds = time.perf_counter() - start
    numbers = dict(numbers, seconds=seconds)
    cache.store(as_dict(case), numbers, arrays)
    return numbers, arrays, seconds


def run_cases(
    name: str,
    cases: Sequence[Any],
    runner: Callable[[Any], tuple[dict, dict]],
    *,
    cache: Cache,
    jobs: int | None = None,
    progress: Progress | bool = True,
) -> list[CachedResult]:
    """Results of ``runner(case)`` for every case, from the cache where possible.

    Parameters
    ----------
    name : str
        Sweep name for the progress lines.
    cases : sequence of frozen dataclasses
    runner : callable
        Module-level function ``case -> (numbers: dict, arrays: dict)`` (picklable).
    cache : Cache
    jobs : int, optional
        Worker processes; default :func:`default_jobs`. ``jobs=1`` runs in this process.
    progress : Progress or bool
        Lines per finished case on stderr (``False`` silences them).

    Returns
    -------
    list of CachedResult
        In the order of ``cases``; ``cached`` tells which were reused.

    Raises
    ------
    SweepError
        After all other cases finished (and were cached), if any case raised.
    """
    report = progress if isinstance(progress, Progress) else Progress(bool(progress))
    jobs = default_jobs() if jobs is None else int(jobs)
    if jobs < 1:
        raise ValueError(f"jobs={jobs} must be at least 1")
    t0 = time.perf_counter()
    results: list[CachedResult | None] = [None] * len(cases)
    todo = []
    for i, case in enumerate(cases):
        hit = cache.load(as_dict(case))
        if hit is not None:
            results[i] = hit
        else:
            todo.append(i)
    n = len(cases)
    report(f"[{name}] {n - len(todo)} of {n} cases from the cache, {len(todo)} to run"
           + (f" on {min(jobs, len(todo))} processes" if todo else ""))
    failures: list[str] = []
    broken: list[int] = []
    done = n - len(todo)

    def finish(i: int, numbers: dict, arrays: dict, seconds: float) -> None:
        nonlocal done
        done += 1
        results[i] = CachedResult(numbers=numbers, arrays=arrays, cached=False,
                                  key=cache.key(as_dict(cases[i])))
        report(f"[{name}] {done}/{n} {_label(cases[i])}: done in {seconds:.1f} s, "
               f"elapsed {time.perf_counter() - t0:.1f} s")

    def fail(i: int, exc: BaseException) -> None:
        failures.append(f"{_label(cases[i])}: {type(exc).__name__}: {exc}")
        report(f"[{name}] {_label(cases[i])} FAILED: {type(exc).__name__}: {exc}")

    if todo and (jobs == 1 or len(todo) == 1):
        for i in todo:
            try:
                finish(i, *_work(runner, cases[i], cache))
            except Exception as exc:  # noqa: BLE001 - reported, re-raised below
                fail(i, exc)
    elif todo:
        workers = min(jobs, len(todo))
        threads = max(1, default_jobs() // workers)
        ctx = multiprocessing.get_context("spawn")
        with cf.ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker,
                                    initargs=(threads,)) as pool:
            futures = {pool.submit(_work, runner, cases[i], cache): i for i in todo}
            try:
                for fut in cf.as_completed(futures):
                    i = futures[fut]
                    try:
                        finish(i, *fut.result())
                    except cf.process.BrokenProcessPool:
                        broken.append(i)
                    except Exception as exc:  # noqa: BLE001 - reported, re-raised below
                        fail(i, exc)
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                raise
        if broken:
            # Typically a script without ``if __name__ == "__main__":`` (spawned workers
            # re-import it), or a worker killed from outside: finish here, in this process.
            report(f"[{name}] the worker processes died (a script calling the workbench needs "
                   f"an 'if __name__ == \"__main__\":' guard for jobs > 1); running the "
                   f"{len(broken)} remaining cases in this process")
            for i in sorted(broken):
                try:
                    finish(i, *_work(runner, cases[i], cache))
                except Exception as exc:  # noqa: BLE001 - reported, re-raised below
                    fail(i, exc)
    if failures:
        raise SweepError(f"{len(failures)} of {n} {name} cases failed (the others are cached): "
                         + "; ".join(failures))
    return results  # type: ignore[return-value]


def find_result(cases: Sequence[Any], results: Sequence[CachedResult], what: str,
                **match: Any) -> CachedResult:
    """The result of the case whose attributes equal ``match`` (``KeyError`` naming ``what``)."""
    for case, result in zip(cases, results):
        if all(getattr(case, k) == v for k, v in match.items()):
            return result
    wanted = ", ".join(f"{k}={v!r}" for k, v in match.items())
    raise KeyError(f"no {what} case for {wanted}")
