"""Simulation at scale: held closed loops without restarts, snapshots and closed loops at n = 10^4.

``python benchmarks/bench_simulate.py [--parts burgers,showcase,paper] [--T-showcase 5]``

* ``burgers``: the Table 2 closed loop (Burgers n = 61, hold 0.01, T = 5, output dt = 1e-3,
  LQR snapped to the 41-value control set, from ``x01`` and ``x02``). Baseline: the former
  implementation, one SciPy ``solve_ivp(method='Radau')`` per hold interval with the dense
  AD Jacobian (kept below as ``restarted_loop``). New: ``problems.simulate(method='radau',
  hold=0.01)`` (one Radau IIA integrator for the whole loop). Oracle: the baseline at
  ``rtol=1e-12, atol=1e-14``. Target: at least 5x faster, same accuracy.
* ``showcase``: ``problems.reaction_diffusion_2d(n=100)`` (n = 10^4), in a subprocess for its
  own peak memory. ``reduction.pod_adjoint(p, 4)`` (target <= 60 s; oracle: the adjoint's
  gradient against a central difference of the snapshot cost; baseline: the former default,
  which refused to run); then an HJB feedback (POD basis l = 2 from the same snapshot run,
  ``reduction.project``, a box around the uncontrolled run, ``hjb.solve`` on 41^2 nodes,
  ``workbench.HJBFeedback``; built outside the timing) and its closed loop to T (target
  <= 60 s; oracle: the same loop at ``rtol=1e-10``; baseline: the restarted SciPy loop with
  sparse Jacobians on the first 0.5 time units). The loop applies ``workbench.HJBFeedback``
  (``f`` and ``g`` at all 41 controls by one buffered CasADi call); the same loop with
  :class:`FastFeedback`, this script's minimal NumPy version of that law, is timed beside it
  (same controls). Peak memory target <= 4 GB.
* ``paper``: wall time of ``python -m workbench paper`` with a fresh output directory
  (target <= 90 s on 2 cores).
* ``scale``: held closed loops (from ``'bump'``), each at the default tolerances
  (:data:`SCALE_TOLERANCES`, rtol 1e-5, atol 1e-7: the default of ``problems.simulate``
  from ``problems.SCALE_MIN_N`` states) and at the small-n default (rtol 1e-8, atol 1e-10),
  and with
  ``--scale-references`` at a reference tolerance (the oracle of the cost):
  n = 10^4 (``reaction_diffusion_2d(n=100)``, the LQR law of the linearization clipped to
  the bounds, hold 0.05, output dt 0.01, T = 3, target <= 5 s; reference rtol 1e-12;
  baseline: the restarted SciPy loop with sparse Jacobians on the first 0.5 time units);
  the L-shape FEM problem ``allen_cahn_lshape(6)`` (n = 12033, mass matrix, LQR of
  ``riccati_basis(p, 4)``, dt = hold = 0.05, T = 3, target <= 30 s; reference rtol 1e-10);
  build + ``reduction.project`` onto 4 sine modes at n = 10^5 (target <= 10 s) and the
  README's 1-D reaction-diffusion problem there (proportional output feedback,
  ``--T-scale-1d``, target <= 30 s at T = 3; reference rtol 1e-10). Also the cost of one
  evaluation of ``f`` by CasADi's SX interpreter and by the affine split
  (``problems.splitting``) that the loops use. The targets are judged in CPU seconds (the
  machine is shared; wall time is printed beside them).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import scipy.integrate

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

import problems  # noqa: E402


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3


def held_cost(problem, t, y, u) -> float:
    decay = np.exp(-problem.discount * t)
    return float(np.sum(0.5 * np.diff(t) * (problem.g(y[:-1], u[:-1]) * decay[:-1]
                                            + problem.g(y[1:], u[:-1]) * decay[1:])))


def restarted_loop(problem, x0, T, feedback, *, dt, hold, rtol, atol, sparse=False):
    """The former held loop: one ``solve_ivp`` (Radau) per hold interval, AD Jacobian.

    Returns (cost, u, seconds). ``sparse=False`` is the former ``simulate(method='radau',
    hold=...)`` (dense ``f_y``, ``Problem.g``/``h`` on the whole trajectory).
    """
    fn = problem.functions
    t = dt * np.arange(int(round(T / dt)) + 1)
    per = int(round(hold / dt))
    y = np.empty((len(t), problem.n))
    u = np.empty((len(t), problem.m))
    y[0] = x0
    start, cpu = time.perf_counter(), time.process_time()
    for k0 in range(0, len(t) - 1, per):
        k1 = min(k0 + per, len(t) - 1)
        uk = feedback(y[k0])
        u[k0:k1] = uk
        jac = ((lambda s, yy: fn.f_y(yy, uk).sparse()) if sparse
               else (lambda s, yy: np.asarray(fn.f_y(yy, uk))))
        sol = scipy.integrate.solve_ivp(
            lambda s, yy: np.asarray(fn.f(yy, uk)).reshape(-1), (t[k0], t[k1]), y[k0],
            method="Radau", t_eval=t[k0:k1 + 1], jac=jac, rtol=rtol, atol=atol)
        if sol.status != 0:
            raise RuntimeError(sol.message)
        y[k0 + 1:k1 + 1] = sol.y.T[1:]
    u[-1] = feedback(y[-1])
    # the former simulate's post-processing: running cost, output, held cost
    problem.g(y, u), problem.h(y)
    cost = held_cost(problem, t, y, u)
    return cost, u, (time.perf_counter() - start, time.process_time() - cpu)


def part_burgers() -> list[dict]:
    import hjb
    import reduction

    p = problems.burgers()
    lin = p.linearize()
    K = reduction.lqr(lin.A, lin.B, lin.Q, lin.R, S=lin.S, discount=lin.discount).K
    U = np.linspace(-5.0, 5.0, 41)[:, None]
    fb = lambda y: U[hjb.snap(U, -(K @ y)[None])[0]]  # noqa: E731
    T, dt, hold = 5.0, 1e-3, 1e-2
    rows = []
    for s in ("x01", "x02"):
        x0 = p.initial_states[s]
        ref, u_ref, (ref_s, _) = restarted_loop(p, x0, T, fb, dt=dt, hold=hold, rtol=1e-12,
                                                atol=1e-14)
        old, u_old, (old_s, old_cpu) = restarted_loop(p, x0, T, fb, dt=dt, hold=hold, rtol=1e-8,
                                                      atol=1e-10)
        start, cpu = time.perf_counter(), time.process_time()
        tr = problems.simulate(p, x0, T, feedback=fb, method="radau", dt=dt, hold=hold)
        new_s, new_cpu = time.perf_counter() - start, time.process_time() - cpu
        rows.append(dict(state=s, old_s=old_s, new_s=new_s, ratio=old_s / new_s,
                         old_cpu=old_cpu, new_cpu=new_cpu, cpu_ratio=old_cpu / new_cpu,
                         old_err=abs(old / ref - 1), new_err=abs(tr.cost / ref - 1), cost=tr.cost,
                         ref=ref, ref_s=ref_s,
                         switches=int(np.sum(np.any(tr.u[:-1:10] != u_ref[:-1:10], axis=1))),
                         message=tr.message))
    return rows


class FastFeedback:
    """``workbench.HJBFeedback``'s control law with ``f`` and ``g`` at all K controls in one
    buffered call of ``f.map(K)`` / ``g.map(K)`` (built once), instead of ``Problem.f`` on
    ``K`` repeated rows (which builds a map and converts the arrays on every call)."""

    def __init__(self, feedback) -> None:
        from problems.integrators import FastCall

        fn = feedback.problem.functions
        self.fb = feedback
        self.K, self.n = len(feedback.controls), feedback.problem.n
        self.f = FastCall(fn.f.map(self.K))
        self.g = FastCall(fn.g.map(self.K))
        self.Y = np.empty((self.K, self.n))

    def __call__(self, y: np.ndarray) -> np.ndarray:
        fb = self.fb
        dv = fb.W @ fb.gradient((y @ fb.W)[None])[0]
        self.Y[:] = y
        H = self.f(self.Y, fb.controls).reshape(self.K, self.n) @ dv + self.g(self.Y, fb.controls)
        return fb.controls[int(np.argmin(H))]


def part_showcase(T_loop: float, with_hjbfeedback: bool) -> dict:
    import hjb
    import reduction
    import workbench

    out: dict = {}
    start = time.perf_counter()
    p = problems.reaction_diffusion_2d(n=100)
    out["build_s"] = time.perf_counter() - start
    out["n"] = p.n
    # the former default: explicit Euler with dt = 1e-3 (checked)
    try:
        problems.simulate(p, np.zeros(p.n), 2 * np.pi, control=np.sin, dt=1e-3)
        out["old_default"] = "ran"
    except ValueError as exc:
        out["old_default"] = str(exc).split(";")[0]
    start, cpu = time.perf_counter(), time.process_time()
    basis = reduction.pod_adjoint(p, 4)
    out["pod_adjoint_s"] = time.perf_counter() - start
    out["pod_adjoint_cpu"] = time.process_time() - cpu
    out["pod_adjoint_peak_mb"] = peak_mb()
    run, adj = basis.info["trajectory"], basis.info["adjoint"]
    out["integrator"] = basis.info["integrator"]
    out["snapshots"] = basis.info["snapshots"]
    out["forward_s"] = run.elapsed
    # oracle: the adjoint's gradient against a central difference of the snapshot cost
    d = np.random.default_rng(0).standard_normal(p.n) * 0.01
    eps = 1e-3
    costs = [problems.simulate(p, run.y[0] + sgn * eps * d, run.t[-1], control=np.sin,
                               method="radau", dt=run.dt).cost for sgn in (1, -1)]
    fd = (costs[0] - costs[1]) / (2 * eps)
    out["gradient_err"] = abs(adj.gradient @ d - fd) / abs(fd)

    # HJB feedback from a POD basis of the same snapshot run (not timed with the loop)
    start = time.perf_counter()
    pod = reduction.pod(p, 2, trajectory=run)
    model = reduction.project(p, pod)
    x0 = p.initial_states["bump"]
    free = problems.simulate(p, x0, T_loop, method="radau", dt=0.05)
    lo, hi = reduction.box_from_states(pod, np.vstack([free.y, run.y]), margin=0.2)
    controls = np.linspace(-5.0, 5.0, 41)[:, None]
    sol = hjb.solve(model.f, model.g, hjb.Grid.uniform(lo, hi, (41, 41)), controls,
                    discount=p.discount, settings=hjb.GridSettings(progress=False))
    fb = workbench.HJBFeedback.from_solution(p, pod, sol)
    out["feedback_build_s"] = time.perf_counter() - start
    out["hjb_message"] = sol.message
    out["uncontrolled_cost"] = free.cost

    fast = FastFeedback(fb)
    states = free.y[:: max(1, len(free.y) // 20)]
    out["feedback_same"] = bool(all(np.array_equal(fast(y), fb(y)) for y in states))
    for name, law in (("hjbfeedback", fb), ("fast", fast)):
        start = time.perf_counter()
        for y in states:
            law(y)
        out[f"{name}_call_s"] = (time.perf_counter() - start) / len(states)

    spent = [0.0, 0]

    def timed(y):
        s = time.perf_counter()
        v = fb(y)
        spent[0] += time.perf_counter() - s
        spent[1] += 1
        return v

    kw = dict(method="radau", dt=0.01, hold=0.01)
    start, cpu = time.perf_counter(), time.process_time()
    tr = problems.simulate(p, x0, T_loop, feedback=timed, **kw)
    out["loop_s"] = time.perf_counter() - start
    out["loop_cpu"] = time.process_time() - cpu
    out["loop_feedback_s"], out["loop_feedback_calls"] = spent
    out["loop_cost"] = tr.cost
    out["loop_message"] = tr.message
    ref = problems.simulate(p, x0, T_loop, feedback=fb, rtol=1e-10, atol=1e-12, **kw)
    out["loop_ref_cost"] = ref.cost
    out["loop_err"] = abs(tr.cost / ref.cost - 1)
    if with_hjbfeedback:  # the same loop with the script's minimal law
        start = time.perf_counter()
        slow = problems.simulate(p, x0, T_loop, feedback=fast, **kw)
        out["loop_hjbfeedback_s"] = time.perf_counter() - start
        out["loop_hjbfeedback_diff"] = abs(slow.cost / tr.cost - 1)
    # baseline on the first 0.5 time units: restarted SciPy Radau with sparse Jacobians
    T0 = min(0.5, T_loop)
    start = time.perf_counter()
    prefix = problems.simulate(p, x0, T0, feedback=fb, **kw)
    out["prefix_new_s"] = time.perf_counter() - start
    base_cost, _, (out["prefix_old_s"], _) = restarted_loop(p, x0, T0, fb, dt=0.01, hold=0.01,
                                                            rtol=1e-8, atol=1e-10, sparse=True)
    out["prefix_T"] = T0
    out["prefix_cost_diff"] = abs(prefix.cost / base_cost - 1)
    out["peak_mb"] = peak_mb()
    return out


def _f_call_seconds(problem, x0, repeats: int = 20) -> str:
    """CPU time of one ``f`` by CasADi's SX graph and by the affine split that the held
    Radau loop uses from ``SPLIT_MIN_N`` states on (``problems.splitting``)."""
    from problems.integrators import FastCall
    from problems.splitting import AffineSplit

    u = np.asarray(problem.set_point[1], dtype=float)
    out = []
    for fn in (problem.functions.f, AffineSplit.from_problem(problem).function):
        f = FastCall(fn)
        cpu = time.process_time()
        for _ in range(repeats):
            f(x0, u)
        out.append((time.process_time() - cpu) / repeats * 1e3)
    return f"one f call {out[0]:.2f} ms CPU by the SX graph, {out[1]:.2f} ms split"


#: Tolerances of part scale's held loops beside the defaults (rtol 1e-8, atol 1e-10): the
#: cost is what users compare, and at these it is right to about 1e-9 relative at scale.
SCALE_TOLERANCES = {"rtol": 1e-5, "atol": 1e-7}


def _timed_loop(p, x0, T, law, *, dt, hold, **tol):
    """One held loop timed as a fresh process runs it: the memo of affine splits
    (``problems.splitting.split_of``) emptied first, so its construction is included."""
    from problems import splitting

    splitting._MEMO.clear()
    start, cpu = time.perf_counter(), time.process_time()
    tr = problems.simulate(p, x0, T, feedback=law, method="radau", dt=dt, hold=hold, **tol)
    return tr, time.perf_counter() - start, time.process_time() - cpu


def _scale_case(lines, title, p, x0, T, law, *, dt, hold, target, references):
    """The held loop at the default tolerances, at SCALE_TOLERANCES and at each reference
    tolerance; relative cost errors against the tightest reference."""
    # the default at this size is SCALE_TOLERANCES (problems.tolerances); the former
    # default, rtol 1e-8, beside it
    rtol, atol = problems.tolerances(p.n)
    runs = [(f"default (rtol {rtol:g}, atol {atol:g})", {}),
            ("rtol 1e-08, atol 1e-10", {"rtol": 1e-8, "atol": 1e-10})]
    runs += [(f"reference rtol {r:g}, atol {r / 100:g}", {"rtol": r, "atol": r / 100})
             for r in references]
    out = [(label, *_timed_loop(p, x0, T, law, dt=dt, hold=hold, **tol)) for label, tol in runs]
    oracle = out[-1][1].cost if references else None
    lines.append(title)
    for k, (label, tr, wall, cpu) in enumerate(out):
        err = "" if oracle is None or k == len(out) - 1 else (
            f"  rel err {abs(tr.cost - oracle) / abs(oracle):.1e}")
        met = f"   target <= {target:g} CPU s {'met' if cpu <= target else 'NOT met'}" if k < 2 else ""
        lines.append(f"  {label:32} {wall:6.1f} s (CPU {cpu:5.1f} s)  cost {tr.cost:.13f}{err}{met}")
        lines.append(f"    ({tr.message})")


def part_scale(T_1d: float, references: bool) -> list[str]:
    """Held closed loops at n = 10^4, 12033 (FEM, mass matrix) and 10^5, and build +
    project at n = 10^5 (see the module docstring). Timings are CPU seconds."""
    import reduction
    from problems import splitting

    sys.path.insert(0, str(HERE))
    from bench_openloop import readme_problem

    lines = []
    p = problems.reaction_diffusion_2d(n=100)
    x0 = p.initial_states["bump"]
    lo, hi = p.control_bounds
    K = reduction.LQRResult.from_problem(p).K
    law = lambda y: np.clip(-(K @ y), lo, hi)  # noqa: E731
    T, hold, dt = 3.0, 0.05, 0.01
    _scale_case(lines, f"reaction_diffusion_2d(n=100), n = {p.n}, LQR clipped, hold {hold}, "
                f"T = {T:g} ({_f_call_seconds(p, x0)})", p, x0, T, law, dt=dt, hold=hold,
                target=5, references=(1e-12,) if references else ())
    prefix = 0.5
    head, head_s, _ = _timed_loop(p, x0, prefix, law, dt=dt, hold=hold)
    old_cost, _, (old_s, _) = restarted_loop(p, x0, prefix, law, dt=dt, hold=hold, rtol=1e-8,
                                             atol=1e-10, sparse=True)
    lines.append(f"  first {prefix:g} time units: held {head_s:.1f} s, restarted SciPy (sparse) "
                 f"{old_s:.1f} s = {old_s / head_s:.1f}x; costs differ by "
                 f"{abs(head.cost - old_cost) / old_cost:.1e}")

    fem = problems.allen_cahn_lshape(6)
    lq = reduction.riccati_basis(fem, 4).info["lqr"]
    _scale_case(lines, f"allen_cahn_lshape(6), n = {fem.n} (mass matrix), LQR of riccati_basis(p, 4), "
                f"hold 0.05, dt 0.05, T = 3", fem, fem.initial_states["bump"], 3.0, lq.feedback,
                dt=0.05, hold=0.05, target=30, references=(1e-10,) if references else ())

    start = time.process_time()
    p, x0 = readme_problem(10**5)
    build = time.process_time() - start
    mesh = p.mesh
    V = np.linalg.qr(np.column_stack([np.sin(k * np.pi * mesh.x) for k in range(1, 5)]))[0]
    start = time.process_time()
    splitting._MEMO.clear()
    model = reduction.project(p, reduction.Basis.from_vectors(V, method="sine"),
                              structure="polynomial")
    proj = time.process_time() - start
    lines.append(f"README 1-D reaction-diffusion, n = {p.n}: built in {build:.1f} CPU s, "
                 f"reduction.project onto 4 sine modes ({model.structure}, degrees "
                 f"{model.degrees}) {proj:.1f} CPU s; together {build + proj:.1f} s   target "
                 f"<= 10 CPU s {'met' if build + proj <= 10 else 'NOT met'}")
    lo, hi = p.control_bounds
    _scale_case(lines, f"README 1-D reaction-diffusion, n = {p.n} ({_f_call_seconds(p, x0)}), "
                f"u = -5 z clipped, hold {hold}, T = {T_1d:g}", p, x0, T_1d,
                lambda y: np.clip(-5.0 * p.h(y), lo, hi), dt=dt, hold=hold, target=30,
                references=(1e-10,) if references else ())
    return lines


def part_paper() -> tuple[float, float]:
    """Wall and CPU seconds (user + system of the run and its workers)."""
    with tempfile.TemporaryDirectory() as tmp:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "workbench", "paper", "--out", tmp, "--no-progress"],
                       cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        return time.perf_counter() - start, cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--parts", default="burgers,showcase,paper")
    parser.add_argument("--T-showcase", type=float, default=5.0, help="closed-loop horizon at n = 10^4")
    parser.add_argument("--T-scale-1d", type=float, default=3.0,
                        help="closed-loop horizon of part scale at n = 10^5")
    parser.add_argument("--scale-references", action="store_true",
                        help="part scale: also the reference runs (rtol 1e-12 at n = 10^4, 1e-10 "
                             "else; several CPU minutes)")
    parser.add_argument("--no-hjbfeedback-loop", action="store_true",
                        help="skip the n = 10^4 loop with the script's minimal feedback law")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:  # the showcase in its own process (its own peak memory)
        print(json.dumps(part_showcase(args.T_showcase, not args.no_hjbfeedback_loop)))
        return 0
    parts = args.parts.split(",")
    ok = True
    if "burgers" in parts:
        rows = part_burgers()
        print("Burgers n = 61, hold 0.01, T = 5, LQR snapped to 41 controls "
              "(oracle: restarted SciPy Radau at rtol 1e-12)")
        print(f"{'state':6} {'restarted s':>11} {'held s':>8} {'speed-up':>8} {'CPU s old/new':>14} "
              f"{'CPU x':>6} {'rel err old':>11} {'rel err new':>11} {'ctrl diffs':>10}  target >= 5x")
        for r in rows:
            print(f"{r['state']:6} {r['old_s']:11.3f} {r['new_s']:8.3f} {r['ratio']:7.1f}x "
                  f"{r['old_cpu']:6.2f}/{r['new_cpu']:<6.2f} {r['cpu_ratio']:5.1f}x "
                  f"{r['old_err']:11.1e} {r['new_err']:11.1e} {r['switches']:10d}  "
                  f"{'met' if r['ratio'] >= 5 else 'NOT met'}")
            ok &= r["ratio"] >= 5
        print(f"  ({rows[0]['message']})")
    if "showcase" in parts:
        cmd = [sys.executable, __file__, "--child", "--T-showcase", str(args.T_showcase)]
        cmd += ["--no-hjbfeedback-loop"] if args.no_hjbfeedback_loop else []
        res = subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, text=True)
        out = json.loads(res.stdout.strip().splitlines()[-1])
        print(f"\nreaction_diffusion_2d(n=100): n = {out['n']} (built in {out['build_s']:.1f} s)")
        print(f"  former default: {out['old_default']}")
        met = out["pod_adjoint_s"] <= 60
        print(f"  pod_adjoint(p, 4)       {out['pod_adjoint_s']:7.1f} s  (CPU {out['pod_adjoint_cpu']:.1f} s; {out['integrator']}, "
              f"{out['snapshots']} snapshots, forward run {out['forward_s']:.1f} s); gradient vs "
              f"central difference: rel err {out['gradient_err']:.1e}   target <= 60 s "
              f"{'met' if met else 'NOT met'}")
        ok &= met
        met = out["loop_s"] <= 60
        print(f"  HJB feedback built in {out['feedback_build_s']:.1f} s ({out['hjb_message']})")
        print(f"  feedback per call: workbench.HJBFeedback {out['hjbfeedback_call_s'] * 1e3:.0f} ms, "
              f"buffered f.map(41)/g.map(41) {out['fast_call_s'] * 1e3:.1f} ms (same controls at "
              f"20 states: {out['feedback_same']})")
        print(f"  closed loop to T={args.T_showcase:g}    {out['loop_s']:7.1f} s  (CPU {out['loop_cpu']:.1f} s; workbench.HJBFeedback, "
              f"{out['loop_feedback_calls']} calls, {out['loop_feedback_s']:.1f} s of it); cost "
              f"{out['loop_cost']:.6g} vs rtol 1e-10: rel err {out['loop_err']:.1e} "
              f"(uncontrolled {out['uncontrolled_cost']:.6g})   target <= 60 s "
              f"{'met' if met else 'NOT met'}")
        ok &= met
        if "loop_hjbfeedback_s" in out:
            print(f"  same loop with the minimal NumPy law (FastFeedback): {out['loop_hjbfeedback_s']:.1f} s "
                  f"(cost differs by {out['loop_hjbfeedback_diff']:.1e})")
        print(f"  first {out['prefix_T']:g} time units: held {out['prefix_new_s']:.1f} s, "
              f"restarted SciPy (sparse) {out['prefix_old_s']:.1f} s = "
              f"{out['prefix_old_s'] / out['prefix_new_s']:.1f}x; costs differ by "
              f"{out['prefix_cost_diff']:.1e}")
        met = out["peak_mb"] <= 4000
        print(f"  peak memory {out['peak_mb']:.0f} MB (after pod_adjoint "
              f"{out['pod_adjoint_peak_mb']:.0f} MB)   target <= 4 GB {'met' if met else 'NOT met'}")
        print(f"  ({out['loop_message']})")
        ok &= met
    if "scale" in parts:
        print(f"\nheld closed loops at scale (load average {os.getloadavg()[0]:.1f})")
        for line in part_scale(args.T_scale_1d, args.scale_references):
            print(line, flush=True)
    if "paper" in parts:
        seconds, cpu = part_paper()
        met = seconds <= 90
        print(f"\npython -m workbench paper (fresh output): {seconds:.0f} s (CPU {cpu:.0f} s; "
              f"1-min load average at the end {open('/proc/loadavg').read().split()[0]})   target <= 90 s "
              f"{'met' if met else 'NOT met'}")
        ok &= met
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
