"""Greedy multi-point Riccati basis and parametric feedback: closed-loop costs against the
one-point Riccati basis, POD-adjoint and the open-loop optimum.

Part ``greedy`` (cases where the one-point basis is expected to be weak: large initial
states of nonlinear problems):

* ``burgers``: the paper's Burgers example (n = 61) from ``0.6 (1 - x)^2`` (three times x02),
  41 controls in [-5, 5];
* ``allen_cahn``: ``problems.allen_cahn()`` (unstable origin, n = 61) from ``cos(pi x / 2)``
  (amplitude 1), 41 controls in [-2, 2];
* ``rd2d``: the 2-D showcase ``reaction_diffusion_2d(n=15, reaction='cubic')`` (225 states)
  from twice its ``'patch'`` state, 41 controls in [-5, 5].

For each rank l the bases are: ``Ricc`` (one point, the set point), ``RiccGreedy-hjb``
(:func:`reduction.greedy_riccati_basis` with the HJB-residual indicator
:class:`workbench.greedy.HJBResidual` on snapshots every 0.25 of the uncontrolled and LQR
runs from the test state), ``RiccGreedy-hjbCL`` (the same on the LQR closed-loop snapshots
only, where the controlled state goes), ``RiccGreedy-gap`` (indicator
:class:`workbench.greedy.ClosedLoopGap` on the test state and the problem's named initial
states), ``PODadj`` (adjoint snapshots of ``u = sin t`` on [0, 2 pi], Radau, dt 0.01). Every
basis is evaluated the same way: the study's HJB grid (41, 15, 9 nodes per axis for
l = 1, 2, 3) on the box around the uncontrolled and LQR runs from the test state (margin
0.2), the full-order feedback (exact minimizer of the Hamiltonian over the control bounds,
``minimizer='exact'``, so that the 41-value set's quantization does not hide differences)
held every 0.05 on [0, 5] (Radau, output every 0.01). The
oracle is the bounded open-loop optimum on the same 100 hold intervals
(``workbench.open_loop_optimum``), single shooting, re-simulated like the feedbacks (the
optimizer's objective printed beside it). The gap is ``(J - J_ol) / J_ol``. Columns ``ind0`` / ``ind`` are the mean
HJB-residual indicator over the training snapshots of the one-point and of the final basis.

Part ``parametric``: ``problems.parametric_burgers(nu=(0.1, 0.3))`` from x02, rank 3, at
nu = 0.1, 0.15, 0.2, 0.25, 0.3: ``per-value`` (Riccati basis and grid HJB of the problem at
that nu), ``param-fixed`` (the parametric basis over nu in {0.1, 0.2, 0.3}, HJB solved at that
nu: ``reduction.FixedParameter``), ``param-range`` (the same basis, ONE HJB on the grid of
``(W'x, nu)``, 9^3 x 5 nodes, nu in [0.1, 0.3]; the feedback takes ``(x, nu)``), against
the open-loop optimum at that nu.

Timings: the greedy bases' construction time is given as a ratio to the one-point Riccati
basis (same run). Machine shared with other jobs: absolute seconds are inflated.

Run: ``python benchmarks/bench_greedy.py [--quick] [--part greedy|parametric|all]
[--cases burgers,allen_cahn,rd2d] [--figure out/bench_greedy.png] [--json out/bench_greedy.json]``
(``--quick``: rank 3 only, burgers and allen_cahn, 4 trials, 3 nu values).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import hjb  # noqa: E402
import problems  # noqa: E402
import reduction  # noqa: E402
from workbench import GridHJB, default_nodes  # noqa: E402
from workbench.feedback import HJBFeedback, linear_feedback  # noqa: E402
from workbench.greedy import ClosedLoopGap, HJBResidual, training_states  # noqa: E402
from workbench.openloop import OpenLoopSettings, open_loop_optimum  # noqa: E402

T, HOLD, DT = 5.0, 0.05, 0.01
NODES = {1: 41, 2: 15, 3: 9}
# The feedback's minimizer: exact (clipped formula over [lo, hi]) rather than the discrete set,
# so that the control set's quantization does not hide differences between bases.
MINIMIZER = "exact"
# The oracle: single shooting. Radau collocation on the same 100 intervals reached the same
# re-simulated cost (to 4e-8 for Burgers) with an objective 0.27 % below it there; shooting's
# objective is within 0.05 % of it, the rest being the trapezoidal rule on the output grid.
OPEN_LOOP = "shooting"
METHODS = ("Ricc", "RiccGreedy-hjb", "RiccGreedy-hjbCL", "RiccGreedy-gap", "PODadj")


def case(name: str):
    """Problem, test state, control set, training states for the gap indicator."""
    if name == "burgers":
        p = problems.burgers()
        x0 = 0.6 * (1 - p.mesh.x) ** 2
        U = hjb.control_grid((-5.0, 5.0, 41))
    elif name == "allen_cahn":
        p = problems.allen_cahn()
        x0 = np.cos(np.pi * p.mesh.x / 2)
        U = hjb.control_grid((-2.0, 2.0, 41))
    elif name == "rd2d":
        p = problems.reaction_diffusion_2d(n=15)
        x0 = 2.0 * p.initial_states["patch"]
        U = hjb.control_grid((-5.0, 5.0, 41))
    else:
        raise ValueError(f"case must be one of ['burgers', 'allen_cahn', 'rd2d'], got {name!r}")
    train = np.vstack([x0] + list(p.initial_states.values()))
    return p, x0, U, train


def reference_runs(p, x0, every):
    return training_states(p, x0[None], T=T, every=every)


def closed_loop(p, basis, x0, U, box_states, nodes):
    """Cost of the HJB feedback of ``basis`` from x0 (study settings), HJB converged."""
    lo, hi = reduction.box_from_states(basis, box_states, coverage=1.0, margin=0.2)
    model = reduction.project(p, basis, deim_box=(lo, hi))
    sol = hjb.solve(model.f, model.g, hjb.Grid.uniform(lo, hi, (nodes,) * basis.rank), U,
                    discount=p.discount, settings=hjb.GridSettings(progress=False))
    fb = HJBFeedback.from_solution(p, basis, sol, minimizer=MINIMIZER)
    tr = problems.simulate(p, x0, T, feedback=fb, method="radau", dt=DT, hold=HOLD)
    return (tr.cost if tr.success else float("nan")), bool(sol.converged)


def open_loop(p, x0):
    K = reduction.LQRResult.from_problem(p).K
    guess = problems.simulate(p, x0, T, feedback=linear_feedback(K), method="radau", dt=DT)
    t = time.perf_counter()
    res = open_loop_optimum(p, x0, T, intervals=int(round(T / HOLD)), dt=DT,
                            initial_guess=guess if guess.success else None,
                            settings=OpenLoopSettings(formulation=OPEN_LOOP))
    return dict(cost=res.trajectory.cost, objective=res.objective, success=bool(res.success),
                seconds=time.perf_counter() - t)


def pod_adjoint(p, rank):
    return reduction.pod_adjoint(p, rank, control=lambda t: np.full(p.m, np.sin(t)), T=2 * np.pi,
                                 dt=1e-2, method="radau")


def greedy_part(names, ranks, trials, log):
    rows = []
    for name in names:
        p, x0, U, train = case(name)
        log(f"[{name}] reference runs and open-loop optimum")
        Y = reference_runs(p, x0, DT)
        C = reference_runs(p, x0, 0.25)
        C_cl = C[C.shape[0] // 2:]  # training_states: the uncontrolled run, then the LQR run
        ol = open_loop(p, x0)
        log(f"[{name}] open loop: cost {ol['cost']:.6g} (objective {ol['objective']:.6g}, "
            f"{ol['seconds']:.0f} s)")
        hjb_ind = {r: HJBResidual(controls=U, hjb=GridHJB(NODES[r], minimizer=MINIMIZER), box_states=Y)
                   for r in ranks}
        every = {r: GridHJB(default_nodes(r), minimizer=MINIMIZER) for r in range(1, max(ranks) + 1)}
        gap = ClosedLoopGap.from_states(p, train, T=T, dt=DT, hold=HOLD,
                                        hjb_settings=HJBResidual(controls=U, box_states=Y, hjb=every),
                                        open_loop=OpenLoopSettings(formulation=OPEN_LOOP))
        log(f"[{name}] gap indicator: optima of {train.shape[0]} training states "
            f"{np.round(gap.optima, 6).tolist()}")
        for r in ranks:
            t = time.perf_counter()
            ricc = reduction.riccati_basis(p, r)
            t_ricc = time.perf_counter() - t
            bases, seconds = {"Ricc": ricc}, {"Ricc": t_ricc}
            t = time.perf_counter()
            loop = reduction.GreedySettings(max_trials=trials)
            bases["RiccGreedy-hjb"] = reduction.greedy_riccati_basis(
                p, r, candidates=C, indicator=hjb_ind[r], settings=loop)
            seconds["RiccGreedy-hjb"] = time.perf_counter() - t
            t = time.perf_counter()
            bases["RiccGreedy-hjbCL"] = reduction.greedy_riccati_basis(
                p, r, candidates=C_cl, indicator=hjb_ind[r], settings=loop)
            seconds["RiccGreedy-hjbCL"] = time.perf_counter() - t
            t = time.perf_counter()
            gap_r = ClosedLoopGap(states=gap.states, optima=gap.optima, objectives=gap.objectives,
                                  hjb=HJBResidual(controls=U, hjb=GridHJB(NODES[r], minimizer=MINIMIZER),
                                                  box_states=gap.hjb.box_states))
            bases["RiccGreedy-gap"] = reduction.greedy_riccati_basis(
                p, r, candidates=gap.states, indicator=gap_r,
                settings=reduction.GreedySettings(max_trials=min(trials, 3)))
            seconds["RiccGreedy-gap"] = time.perf_counter() - t
            t = time.perf_counter()
            bases["PODadj"] = pod_adjoint(p, r)
            seconds["PODadj"] = time.perf_counter() - t
            ind0 = float(np.mean(hjb_ind[r](p, ricc, C)[0]))
            for m in METHODS:
                b = bases[m]
                cost, conv = closed_loop(p, b, x0, U, Y, NODES[r])
                ind = float(np.mean(hjb_ind[r](p, b, C)[0]))
                row = dict(case=name, rank=r, method=m, cost=cost, converged=conv,
                           optimum=ol["cost"], objective=ol["objective"],
                           gap=(cost - ol["cost"]) / ol["cost"], indicator0=ind0, indicator=ind,
                           seconds=seconds[m], seconds_ratio=seconds[m] / t_ricc)
                if m.startswith("RiccGreedy"):
                    info = b.info
                    row.update(points=list(info["points"]), indicator_name=info["indicator"],
                               history=[float(h) for h in info["indicator_history"]],
                               tried=[float(s.mean) for s in info["steps"]],
                               trials=[s.status for s in info["steps"]],
                               skipped=len(info["skipped"]), message=info["message"])
                rows.append(row)
                log(f"[{name}] l={r} {m:15s} cost {cost:.6f} gap {100 * row['gap']:+.4f} % "
                    f"indicator {ind:.4g} (one-point {ind0:.4g})")
    return rows


def parametric_part(values, log):
    p = problems.parametric_burgers(nu=(0.1, 0.3))
    x0 = p.initial_states["x02"]
    U = hjb.control_grid((-5.0, 5.0, 41))
    r, nodes, p_nodes = 3, NODES[3], 5
    samples = [{"nu": 0.1}, {"nu": 0.2}, {"nu": 0.3}]
    pb = reduction.parametric_basis(p, r, samples=samples)
    model = reduction.project(p, pb)
    aug = p.augmented()
    Y = {v: reference_runs(p.at(nu=v), x0, DT) for v in values}
    lo, hi = reduction.box_from_states(pb, np.vstack(list(Y.values())), coverage=1.0, margin=0.2)
    plo, phi = p.parameter_bounds
    t = time.perf_counter()
    grid = hjb.Grid.uniform(np.r_[lo, plo], np.r_[hi, phi], (nodes,) * r + (p_nodes,))
    sol_range = hjb.solve(model.f, model.g, grid, U, discount=p.discount,
                          settings=hjb.GridSettings(progress=False))
    t_range = time.perf_counter() - t
    fb_range = HJBFeedback.from_solution(aug, model.basis, sol_range, minimizer=MINIMIZER)
    log(f"[parametric] one HJB on {grid.shape} nodes: converged {sol_range.converged}, "
        f"{t_range:.1f} s")
    rows = []
    for v in values:
        q = p.at(nu=v)
        ol = open_loop(q, x0)
        out = {}
        # per value: its own Riccati basis and HJB
        b = reduction.riccati_basis(q, r)
        t = time.perf_counter()
        out["per-value"] = closed_loop(q, b, x0, U, Y[v], nodes) + (time.perf_counter() - t,)
        # parametric basis, HJB at the fixed value (slice of the parametric reduced model)
        t = time.perf_counter()
        lo_v, hi_v = reduction.box_from_states(pb, Y[v], coverage=1.0, margin=0.2)
        sl = reduction.FixedParameter.of(model, p, nu=v)
        sol = hjb.solve(sl.f, sl.g, hjb.Grid.uniform(lo_v, hi_v, (nodes,) * r), U,
                        discount=p.discount, settings=hjb.GridSettings(progress=False))
        fb = HJBFeedback.from_solution(q, pb, sol, minimizer=MINIMIZER)
        tr = problems.simulate(q, x0, T, feedback=fb, method="radau", dt=DT, hold=HOLD)
        out["param-fixed"] = (tr.cost, bool(sol.converged), time.perf_counter() - t)
        # parametric basis, one HJB for the range: the feedback takes (x, nu)
        tr = problems.simulate(aug, np.r_[x0, v], T, feedback=fb_range, method="radau", dt=DT,
                               hold=HOLD)
        out["param-range"] = (tr.cost, bool(sol_range.converged), t_range)
        for m, (cost, conv, sec) in out.items():
            rows.append(dict(nu=v, method=m, cost=cost, converged=conv, optimum=ol["cost"],
                             objective=ol["objective"], gap=(cost - ol["cost"]) / ol["cost"],
                             hjb_seconds=sec))
            log(f"[parametric] nu={v:g} {m:12s} cost {cost:.6f} gap "
                f"{100 * (cost - ol['cost']) / ol['cost']:+.4f} %")
    return rows, dict(basis_values=pb.values[:6].tolist(), grid=list(grid.shape),
                      range_converged=bool(sol_range.converged), range_seconds=t_range)


def print_greedy(rows) -> None:
    print("\nGreedy multi-point Riccati basis: closed-loop cost J, gap (J - J_ol) / J_ol, "
          "mean HJB-residual indicator")
    head = (f"{'case':<11} {'l':>1} {'method':<15} {'J':>11} {'gap %':>9} {'J_ol':>11} "
            f"{'ind':>9} {'ind0':>9} {'points':<14} {'t/t_Ricc':>8}")
    print(head)
    print("-" * len(head))
    for row in rows:
        pts = ",".join(str(i) for i in row.get("points", [])) if "points" in row else ""
        print(f"{row['case']:<11} {row['rank']:>1} {row['method']:<15} {row['cost']:>11.6f} "
              f"{100 * row['gap']:>+9.4f} {row['optimum']:>11.6f} {row['indicator']:>9.4g} "
              f"{row['indicator0']:>9.4g} {pts:<14} {row['seconds_ratio']:>8.0f}")
    for name in dict.fromkeys(r["case"] for r in rows):
        o = next(r for r in rows if r["case"] == name)
        print(f"  {name}: open-loop objective (shooting) {o['objective']:.6f}, re-simulated "
              f"{o['optimum']:.6f}")
    print("\nGreedy loops: mean of the loop's own indicator after each kept point, and every "
          "trial (a accepted, r rejected, s skipped: mean of the trial basis)")
    for row in rows:
        if "history" not in row:
            continue
        trials = " ".join(f"{st[0]}:{m:.4g}" for st, m in zip(row["trials"], row["tried"]))
        print(f"  {row['case']:<11} l={row['rank']} {row['method']:<17} "
              f"{' -> '.join(f'{h:.4g}' for h in row['history'])}   [{trials}]")


def print_parametric(rows, extra) -> None:
    print("\nParametric Burgers (nu in [0.1, 0.3], x02, rank 3): closed-loop cost J and gap to "
          "the open-loop optimum at each nu")
    head = f"{'nu':>5} {'method':<12} {'J':>11} {'gap %':>9} {'J_ol':>11} {'conv':>5}"
    print(head)
    print("-" * len(head))
    for row in rows:
        print(f"{row['nu']:>5g} {row['method']:<12} {row['cost']:>11.6f} {100 * row['gap']:>+9.4f} "
              f"{row['optimum']:>11.6f} {str(row['converged']):>5}")
    print(f"  one HJB for the range: grid {extra['grid']}, converged {extra['range_converged']}, "
          f"{extra['range_seconds']:.1f} s; parametric basis values {np.round(extra['basis_values'], 6).tolist()}")


def figure(rows, prows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(r["case"] for r in rows))
    ncols = len(names) + (1 if prows else 0)
    fig, axes = plt.subplots(1, max(ncols, 1), figsize=(4.2 * max(ncols, 1), 3.4), squeeze=False)
    for ax, name in zip(axes[0], names):
        sub = [r for r in rows if r["case"] == name]
        ranks = sorted({r["rank"] for r in sub})
        for k, m in enumerate(METHODS):
            g = [100 * next(r["gap"] for r in sub if r["rank"] == l and r["method"] == m) for l in ranks]
            ax.plot(np.array(ranks) + 0.06 * (k - 1.5), g, "o-", label=m)
        ax.set_xticks(ranks)
        ax.set_xlabel("rank l")
        ax.set_ylabel("gap to open loop [%]")
        ax.set_yscale("symlog", linthresh=0.01)
        ax.set_title(name)
        ax.grid(alpha=0.3)
    if rows:
        axes[0][0].legend(fontsize=7)
    if prows:
        ax = axes[0][-1]
        for m in ("per-value", "param-fixed", "param-range"):
            sub = [r for r in prows if r["method"] == m]
            ax.plot([r["nu"] for r in sub], [100 * r["gap"] for r in sub], "o-", label=m)
        ax.set_xlabel("nu")
        ax.set_ylabel("gap to open loop [%]")
        ax.set_title("parametric Burgers, l = 3")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--part", default="all", choices=["greedy", "parametric", "all"])
    parser.add_argument("--cases", default=None)
    parser.add_argument("--figure", default=str(ROOT / "out" / "bench_greedy.png"))
    parser.add_argument("--json", default=str(ROOT / "out" / "bench_greedy.json"))
    args = parser.parse_args()
    names = (args.cases.split(",") if args.cases else
             ["burgers", "allen_cahn"] if args.quick else ["burgers", "allen_cahn", "rd2d"])
    ranks = (3,) if args.quick else (1, 2, 3)
    trials = 4 if args.quick else 6
    values = (0.1, 0.2, 0.3) if args.quick else (0.1, 0.15, 0.2, 0.25, 0.3)
    start = time.perf_counter()

    def log(text: str) -> None:
        print(f"{time.perf_counter() - start:7.0f} s  {text}", file=sys.stderr, flush=True)

    warnings.simplefilter("ignore", category=UserWarning)
    rows, prows, extra = [], [], {}
    if args.part in ("greedy", "all"):
        rows = greedy_part(names, ranks, trials, log)
        print_greedy(rows)
    if args.part in ("parametric", "all"):
        prows, extra = parametric_part(values, log)
        print_parametric(prows, extra)
    figure(rows, prows, Path(args.figure))
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(dict(greedy=rows, parametric=prows, extra=extra),
                                          indent=1, default=float))
    print(f"\nfigure: {args.figure}; numbers: {args.json}; {time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
