"""Markdown tables (ours beside the paper's, with oracles) and ``report.md``."""

from __future__ import annotations

import json
import math
import pathlib
import platform
import time

from .paper_values import TABLE1 as PAPER1
from .paper_values import TABLE2 as PAPER2
from .settings import as_dict

__all__ = ["table1_markdown", "table2_markdown", "validation_markdown", "summary_markdown",
           "write_report", "discussion", "findings1", "findings2"]


def _f(x, digits: int = 4) -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and not math.isfinite(x):
        return "nan"
    return f"{x:.{digits}f}" if abs(x) >= 1e-3 or x == 0 else f"{x:.2e}"


def _g(x, digits: int = 5) -> str:
    return "-" if x is None else f"{x:.{digits}g}"


def table1_markdown(t1, variant=None) -> str:
    """Table 1 by method and l: ours, the paper's, the error split and the oracles.

    ``variant``: a second Table 1 result (e.g. the paper's multilinear/Euler scheme on the
    same grids) shown as two more columns.
    """
    s = t1.settings
    extra = " paper's scheme: v_hat vs x'Px | paper's scheme: HJB vs reduced ARE |" if variant else ""
    head = ("| method | l | v_hat vs x'Px (ours) | paper | projection: reduced ARE vs x'Px | "
            "HJB vs reduced ARE |" + extra + " mean x'Px (oracle) | mean reduced-ARE value | HJB grid | dt | "
            "PI iterations | HJB time [s] |")
    lines = [head, "|" + "|".join(["---"] * (head.count("|") - 1)) + "|"]
    for m in s.methods:
        for r in s.ranks:
            n = t1.entry(m, r).numbers
            flag = "" if n["converged"] else " (not converged)"
            more = ""
            if variant:
                vn = variant.entry(m, r).numbers
                more = f" {_f(vn['hjb_error'])} | {_f(vn['discretization_error'])} |"
            lines.append(
                f"| {m} | {r} | {_f(n['hjb_error'])} | {_f(PAPER1[m].get(r))} | {_f(n['projection_error'])} | "
                f"{_f(n['discretization_error'])} |{more} {_g(n['mean_exact_value'])} | {_g(n['mean_reduced_value'])} | "
                f"{'x'.join(map(str, n['grid_shape']))} | {n['hjb_dt']:.2g} | {n['iterations']}{flag} | {n['hjb_seconds']:.1f} |")
    return "\n".join(lines)


def table2_markdown(t2) -> str:
    """Table 2: ours (paper's in parentheses) per method, initial state and l, then the
    reference rows with their oracles."""
    s = t2.settings
    cols = [f"{x}, l={r}" for x in s.initial_states for r in s.ranks]
    lines = ["| feedback | " + " | ".join(cols) + " |", "|" + "|".join(["---"] * (len(cols) + 1)) + "|"]
    for m in s.methods:
        cells = []
        for x in s.initial_states:
            for r in s.ranks:
                ours = t2.entry(m, r).numbers["cost"][x]
                theirs = PAPER2.get(m, {}).get(x, {}).get(r)
                cells.append(f"{_f(ours)} ({_f(theirs)})")
        lines.append(f"| HJB {m} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("| reference | " + " | ".join(s.initial_states) + " | oracle / notes |")
    lines.append("|" + "|".join(["---"] * (len(s.initial_states) + 2)) + "|")
    lq = {x: t2.baseline("LQR", x).numbers for x in s.initial_states}
    lines.append("| LQR (full order, unbounded, held) | " + " | ".join(
        f"{_f(lq[x]['cost'])} ({_f(PAPER2['LQR'].get(x))})" for x in s.initial_states) + " | x'Px of the linearization: "
        + ", ".join(f"{x} {_g(lq[x]['value'])}" for x in s.initial_states) + "; continuous (no hold): "
        + ", ".join(f"{x} {_g(lq[x]['cost_continuous'])}" for x in s.initial_states) + "; max |u|: "
        + ", ".join(f"{x} {lq[x]['max_control']:.3g}" for x in s.initial_states) + " |")
    sn = {x: t2.baseline("LQR_snapped", x).numbers for x in s.initial_states}
    lines.append("| LQR snapped to the control set (held) | " + " | ".join(_f(sn[x]["cost"]) for x in s.initial_states)
                 + f" | -K x clipped to [{s.controls[0]:g}, {s.controls[1]:g}] and rounded to the nearest of the "
                 f"{s.controls[2]} controls: what the discrete control set alone costs |")
    un = {x: t2.baseline("uncontrolled", x).numbers for x in s.initial_states}
    lines.append("| uncontrolled | " + " | ".join(_f(un[x]["cost"]) for x in s.initial_states) + " | u = 0 |")
    ol = {x: t2.baseline("open_loop", x).numbers for x in s.initial_states}
    lines.append("| open-loop optimum (bounded) | " + " | ".join(_f(ol[x]["cost"]) for x in s.initial_states)
                 + " | Ipopt objective: " + ", ".join(f"{x} {_g(ol[x]['objective'], 6)} ({ol[x]['status']}, "
                                                      f"{ol[x]['iterations']} it., {ol[x]['solve_time']:.0f} s)"
                                                      for x in s.initial_states) + " |")
    return "\n".join(lines)


def summary_markdown(t1=None, t2=None) -> str:
    """Compact tables for the README: ours beside the paper's, with the oracle parts.

    Table 1 cells: ``HJB / projection-only (paper)``; Table 2 cells: ``ours (paper)``.
    """
    lines = []
    if t1 is not None:
        s = t1.settings
        lines += ["Table 1 (linear example): mean relative error of v_hat against x'Px over "
                  f"{s.test_vectors} test vectors; each cell is *ours* / *projection only* (reduced ARE, no "
                  "HJB) (*paper*).", "",
                  "| method | " + " | ".join(f"l = {r}" for r in s.ranks) + " |",
                  "|" + "|".join(["---"] * (len(s.ranks) + 1)) + "|"]
        for m in s.methods:
            lines.append(f"| {m} | " + " | ".join(
                f"{_f(t1.entry(m, r).numbers['hjb_error'])} / {_f(t1.entry(m, r).numbers['projection_error'])} "
                f"({_f(PAPER1[m].get(r))})" for r in s.ranks) + " |")
        lines.append("")
    if t2 is not None:
        s = t2.settings
        lines += ["Table 2 (Burgers, n = 61): closed-loop cost on [0, 5], *ours* (*paper*).", "",
                  table2_markdown(t2), ""]
    return "\n".join(lines)


def validation_markdown(v, t2) -> str:
    """Gaps (%) of every feedback to the open-loop optimum, with verdicts."""
    s = t2.settings
    by = {(g.name, g.state): g for g in v.gaps}
    lines = ["| feedback | " + " | ".join(f"{x} gap [%]" for x in s.initial_states) + " | verdict |",
             "|" + "|".join(["---"] * (len(s.initial_states) + 2)) + "|"]
    names = [f"{m} l={r}" for m in s.methods for r in s.ranks] + ["LQR", "LQR_snapped", "uncontrolled"]
    for name in names:
        gs = [by[(name, x)] for x in s.initial_states]
        verdicts = sorted({g.verdict for g in gs})
        lines.append(f"| {name} | " + " | ".join(f"{100 * g.gap:+.3f}" for g in gs) + " | "
                     + ", ".join(verdicts) + " |")
    tol = ", ".join(f"{x} {100 * by[(names[0], x)].tolerance:.3f} %" for x in s.initial_states)
    lines.append("")
    lines.append(f"Tolerance (rtol + |Ipopt objective - re-simulated optimum| / optimum): {tol}. "
                 f"Flagged as bugs: {len(v.bugs)}.")
    for g in v.bugs:
        lines.append(f"- {g.message}")
    for g in v.gaps:
        if g.verdict == "unbounded":
            lines.append(f"- {g.message}")
    return "\n".join(lines)


def findings1(t1) -> dict:
    """The paper's qualitative Table 1 findings, checked on our numbers.

    Returns a dict of name -> bool: ``adjoint_beats_pod`` (PODadj below POD at every
    l >= 2), ``ricc_beats_pod`` (Ricc below POD at every l), ``ricc_decreasing`` (Ricc's
    error decreases with l), ``bt_worst`` (BT the largest error at every l, as printed in
    the paper), ``projection_dominates`` (projection error above the HJB discretization
    error for every entry).
    """
    s = t1.settings
    e = {m: t1.column(m, "hjb_error") for m in s.methods}
    ranks = list(s.ranks)
    out = {}
    if "POD" in e and "PODadj" in e:
        out["adjoint_beats_pod"] = all(a < b for a, b, r in zip(e["PODadj"], e["POD"], ranks) if r >= 2)
    if "POD" in e and "Ricc" in e:
        out["ricc_beats_pod"] = all(a < b for a, b in zip(e["Ricc"], e["POD"]))
    if "Ricc" in e:
        out["ricc_decreasing"] = all(a > b for a, b in zip(e["Ricc"], e["Ricc"][1:]))
    if "BT" in e:
        out["bt_worst"] = all(e["BT"][i] >= max(e[m][i] for m in e) for i in range(len(ranks)))
    out["projection_dominates"] = all(
        t1.entry(m, r).numbers["projection_error"] > t1.entry(m, r).numbers["discretization_error"]
        for m in s.methods for r in s.ranks)
    return out


def findings2(t2) -> dict:
    """The paper's qualitative Table 2 findings, checked on our numbers.

    ``ricc_adj_near_lqr``: HJB-Ricc and HJB-PODadj within 10 % of the held LQR cost
    from x01 at l >= 2 (x01 keeps the LQR control inside the bounds); ``ricc_adj_beat_pod_l1``:
    at l = 1 Ricc and PODadj beat POD from every state; ``feedback_beats_uncontrolled``.
    """
    s = t2.settings
    out = {}
    if "x01" in s.initial_states:
        lq = t2.baseline("LQR", "x01").numbers["cost"]
        near = [abs(t2.entry(m, r).numbers["cost"]["x01"] / lq - 1) < 0.10
                for m in ("Ricc", "PODadj") if m in s.methods for r in s.ranks if r >= 2]
        out["ricc_adj_near_lqr"] = bool(near) and all(near)
    if 1 in s.ranks and {"Ricc", "PODadj", "POD"} <= set(s.methods):
        out["ricc_adj_beat_pod_l1"] = all(
            t2.entry(m, 1).numbers["cost"][x] <= t2.entry("POD", 1).numbers["cost"][x]
            for m in ("Ricc", "PODadj") for x in s.initial_states)
    out["feedback_beats_uncontrolled"] = all(
        t2.entry(m, r).numbers["cost"][x] < t2.baseline("uncontrolled", x).numbers["cost"]
        for m in s.methods for r in s.ranks for x in s.initial_states)
    return out


def box_fractions(settings) -> tuple[float, float]:
    """Max and mean of ``|(W'x)_i| / (a |w_i|_1)`` over the Table 1 test vectors, components,
    methods and ranks: where in the paper's box the test states' reduced coordinates lie."""
    import numpy as np
    import reduction

    from .pipeline import full_basis, shared_problem

    s = settings
    p = shared_problem(s.problem, s.problem_options)
    X = reduction.cube_samples(p.n, s.a, s.test_vectors, seed=s.test_seed)
    fr = []
    for m in s.methods:
        for r in s.ranks:
            b = full_basis(s.problem, s.problem_options, m, s.snapshot_T, s.snapshot_dt).truncate(r)
            fr.append((np.abs(b.reduce(X)) / reduction.reduced_box(b, s.a)[1]).ravel())
    allf = np.concatenate(fr)
    return float(allf.max()), float(allf.mean())


def _mean(xs) -> float:
    xs = list(xs)
    return sum(xs) / len(xs)


def discussion(t1, t2, v, variant=None) -> str:
    """The report's discussion of every difference from the paper, from our numbers.

    ``variant``: Table 1 computed with the paper's HJB scheme (multilinear interpolation,
    explicit Euler foot) on the same grids, if it was run.
    """
    parts = []
    yes = lambda b: "yes" if b else "no"  # noqa: E731
    if t1 is not None:
        s = t1.settings
        f1 = findings1(t1)
        worst_disc = max((t1.entry(m, r).numbers["discretization_error"], m, r) for m in s.methods for r in s.ranks)
        parts.append("### Table 1\n")
        split = (
            "- **Where our error comes from.** Every entry splits into the basis' projection error "
            "(reduced ARE against x'Px, no HJB) and the solver's error (HJB against the reduced ARE). "
            f"The largest solver error of the run is {_f(worst_disc[0])} ({worst_disc[1]}, l = {worst_disc[2]}); "
            f"the projection error is the larger part of every entry: {yes(f1['projection_dominates'])}.")
        if f1["projection_dominates"]:
            split += (" Our Table 1 is therefore, to the solver's accuracy, the projection error of each "
                      "basis, a property of the basis alone.")
        parts.append(split)
        if variant is not None:
            fr = box_fractions(s)
            dv = [variant.entry(m, r).numbers["discretization_error"] for m in s.methods for r in s.ranks]
            pv = {m: variant.column(m, "hjb_error") for m in s.methods}
            above = sum(pv[m][i] > PAPER1[m][r] for m in s.methods for i, r in enumerate(s.ranks)
                        if r in PAPER1[m])
            parts.append(
                "- **The paper's solver.** The same HJBs solved with the paper's scheme (multilinear "
                "interpolation, explicit Euler foot; `hjb_options={'interpolation': 'linear', 'scheme': "
                f"'euler'}}`) on the same grids have solver errors {_f(min(dv))} to {_f(max(dv))} against the "
                "reduced ARE, and total errors "
                + "; ".join(f"{m} " + ", ".join(_f(x) for x in pv[m]) for m in s.methods)
                + f" (l = {', '.join(map(str, s.ranks))}); {above} of {len(dv)} entries exceed the paper's. The "
                f"test vectors' reduced coordinates lie near the origin (|(W'x)_i| / (a |w_i|_1) is at most "
                f"{_f(fr[0], 2)}, on average {_f(fr[1], 2)}, over all methods and ranks), where "
                "multilinear interpolation adds first-order numerical diffusion that a smaller time step does "
                "not remove (the accuracy trap of issue 4). The paper does not give its grid or time step; its "
                "numbers imply a finer grid than ours or a different solver. Where the paper's entry lies "
                "clearly above our projection error (Ricc l = 3, 4: paper 0.0711, 0.0566; PODadj l = 4: 0.0959), "
                "the excess is its solver's error or comes from a different test set.")
        parts.append(
            f"- **Paper's findings.** POD-adjoint beats POD at every l >= 2: {yes(f1.get('adjoint_beats_pod'))}; "
            f"Ricc beats POD at every l: {yes(f1.get('ricc_beats_pod'))}; Ricc's error decreases with l: "
            f"{yes(f1.get('ricc_decreasing'))}. BT is the worst method at every l, as printed in the paper: "
            f"{yes(f1.get('bt_worst'))}.")
        if "BT" in s.methods:
            bt = t1.column("BT", "projection_error")
            parts.append(
                "- **Balanced truncation.** Our BT is the standard square-root method (two Gramian "
                "factors, S^(-1/2), W'V = I); its projection errors are "
                + ", ".join(_f(x) for x in bt) + f" for l = {', '.join(map(str, s.ranks))}, against the paper's "
                + ", ".join(_f(PAPER1['BT'][r]) for r in s.ranks) + ". The paper prints W = Y U_1 S_1^(1/2), "
                "V = Y V_1 S_1^(1/2), which is not biorthogonal (PAPER.md, section 2); a basis built that way "
                "may explain its poor BT row, but we implement the correct method and did not try the printed "
                "one. With the correct method BT is competitive with the Riccati basis at l = 2, 3 (for this "
                "problem Q = 20 C'C, so the observability Gramian carries the cost).")
        parts.append(
            "- **POD.** POD of states under u = sin t from the zero state captures the input-to-state "
            "response but not the cost; its error stalls at about " + _f(t1.column("POD", "hjb_error")[-1])
            + f" at l = {s.ranks[-1]} (paper: " + _f(PAPER1["POD"][s.ranks[-1]]) + "), as in the paper."
            if "POD" in s.methods else "")
        parts.append(
            "- **Discount shift.** lambda = 0 here, so the paper's wrong ARE shift (A - lambda I instead of "
            "A - lambda/2 I) does not matter for Table 1; for Burgers (lambda = 1) we use A - I/2.")
        parts.append(
            "- **Unstated choices** (PAPER.md's Note): the HJB grid and time step (ours: the grids in the "
            "table, the solver's default time step tied to the grid), the test-vector distribution (ours: "
            f"uniform in the cube |x|_inf <= {s.a}, {s.test_vectors} vectors, seed {s.test_seed}) and the snapshot "
            "initial state (ours: zero). The POD rows depend on them; x'Px and the reduced ARE do not depend on "
            "the solver.")
    if t2 is not None:
        s = t2.settings
        f2 = findings2(t2)
        parts.append("\n### Table 2\n")
        lq = {x: t2.baseline("LQR", x).numbers for x in s.initial_states}
        ol = {x: t2.baseline("open_loop", x).numbers for x in s.initial_states}
        ratio = {x: PAPER2["LQR"][x] / lq[x]["cost"] for x in s.initial_states if x in PAPER2["LQR"]}
        if {"x01", "x02"} <= set(s.initial_states):
            parts.append(
                "- **Absolute values.** Our costs are not the paper's: the LQR row is "
                + ", ".join(f"{x} {_f(lq[x]['cost'])} against {_f(PAPER2['LQR'][x])} (paper / ours = {ratio[x]:.3g})" for x in ratio)
                + ". Our LQR cost agrees with its oracle x'Px of the linearization ("
                + ", ".join(f"{x} {_g(lq[x]['value'])}" for x in s.initial_states)
                + "; the rest is the nonlinearity, the finite horizon and the hold), so the difference lies in the "
                "setup, not in the simulation; PAPER.md notes that the printed setup does not reproduce the "
                "paper's absolute values. No rescaling of the output or the cost explains both columns: a "
                "quadratic cost scales both states alike, but the paper's two LQR costs differ by a factor "
                f"{PAPER2['LQR']['x02'] / PAPER2['LQR']['x01']:.3g} and ours by {lq['x02']['cost'] / lq['x01']['cost']:.3g} "
                "(x02 = 0.2 (1 - x)^2 reaches 0.77 near x = -1 and has 13 times the integral of x01 = 0.2 B). "
                "The paper's initial states (or its output) must differ from the printed ones. We did not tune "
                "anything to match; compare the rows relative to each other and to the LQR and open-loop rows.")
        if "x01" in s.initial_states:
            sn = t2.baseline("LQR_snapped", "x01").numbers["cost"]
            hj = [t2.entry(m, r).numbers["cost"]["x01"] for m in s.methods for r in s.ranks if r >= 2]
            parts.append(
                f"- **The control set from x01.** From x01 the HJB feedbacks at l >= 2 cost {_f(min(hj))} to "
                f"{_f(max(hj))}, {100 * (_mean(hj) / ol['x01']['cost'] - 1):.1f} % above the open-loop optimum "
                f"{_f(ol['x01']['cost'])}, while the LQR law costs {_f(lq['x01']['cost'])}. The LQR law rounded to "
                f"the same {s.controls[2]} controls (spacing {(s.controls[1] - s.controls[0]) / (s.controls[2] - 1):g}) "
                f"costs {_f(sn)}: the gap is the discrete control set (|u| <= {lq['x01']['max_control']:.2g} from x01, "
                "so only a few control values are used), not the reduction or the HJB solver.")
        if "x02" in s.initial_states:
            hj2 = [t2.entry(m, r).numbers["cost"]["x02"] for m in s.methods for r in s.ranks if r >= 2]
            parts.append(
                "- **Bounded against unbounded control (x02).** From x02 the LQR control reaches |u| = "
                f"{lq['x02']['max_control']:.3g}, beyond the bound 5 of the HJB control set; the unbounded LQR cost "
                f"{_f(lq['x02']['cost'])} is therefore below the bounded open-loop optimum {_f(ol['x02']['cost'])}. "
                "This is expected, not a bug: the LQR row solves a different (unconstrained) problem. Among "
                f"bounded feedbacks the HJB ones at l >= 2 ({_f(min(hj2))} to {_f(max(hj2))}) are within "
                f"{100 * (max(hj2) / ol['x02']['cost'] - 1):.2f} % of the optimum.")
        parts.append(
            "- **Paper's findings.** HJB-Ricc and HJB-PODadj within 10 % of LQR from x01 for l >= 2: "
            f"{yes(f2.get('ricc_adj_near_lqr'))}; at l = 1 Ricc and PODadj beat POD from both states: "
            f"{yes(f2.get('ricc_adj_beat_pod_l1'))}; every feedback beats the uncontrolled system: "
            f"{yes(f2.get('feedback_beats_uncontrolled'))}. The paper's BT row worsens with l (0.298 to 0.330 "
            "from x01); ours does not: with the correct BT, all four bases give nearly the same feedback at "
            "l >= 2, where the costs differ by less than the control-set effect above.")
        outside = max(max(t2.entry(m, r).numbers["outside"].values()) for m in s.methods for r in s.ranks)
        parts.append(
            "- **Unstated choices**: the Burgers stencil (ours: conservative central differences of w^2/2, "
            "`problems.burgers(stencil=...)`), the HJB box (ours: `box='trajectories'`, the box around W'y(t) of "
            f"the uncontrolled and LQR runs from the initial states, widened by {s.box_margin:g} of its width per "
            f"side; along the closed loops W'x left it in at most {100 * outside:.1f} % of the samples, where the "
            "gradient of the nearest box point is used), grid and time step, and the zero-order hold of the "
            f"discontinuous feedback in the cost simulation (ours: {s.hold:g}, so the open-loop problem has "
            f"{s.intervals} intervals and every held feedback is feasible for it).")
    if v is not None:
        parts.append("\n### Open-loop validation\n")
        n_ok = sum(g.verdict == "ok" for g in v.gaps)
        parts.append(
            f"- {n_ok} of {len(v.gaps)} feedback runs are above the open-loop optimum within tolerance; "
            f"{len(v.bugs)} beat it by more than the tolerance (flagged as bugs above); "
            f"{sum(g.verdict == 'unbounded' for g in v.gaps)} use controls outside the bounds and are not "
            "comparable.")
    return "\n".join(p for p in parts if p)


def solver_line(result) -> str:
    """One sentence on the HJB solves of a table: scheme, convergence, time steps."""
    ns = [r.numbers for r in result.results]
    first = ns[0]
    conv = sum(bool(n["converged"]) for n in ns)
    dts = [n["hjb_dt"] for n in ns]
    return (f"HJB solves: `hjb.solve` defaults ({first['method']} iteration, {first['interpolation']} "
            f"interpolation, {first['scheme']} foot, time step tied to the grid: {min(dts):.2g} to "
            f"{max(dts):.2g}); {conv} of {len(ns)} converged; grids per l: "
            + ", ".join(f"l = {r}: {n}^{r}" for r, n in result.settings.grid if r in result.settings.ranks) + ".")


def write_report(out: pathlib.Path, *, t1=None, t2=None, v=None, variant=None, figures=(),
                 timings=None, quick: bool = False) -> pathlib.Path:
    """Write ``out/report.md`` with the tables, figures, settings and discussion."""
    out = pathlib.Path(out)
    lines = ["# Reproduction of Alla, Schmidt, Haasdonk: MOR + HJB feedback control",
             "",
             f"Generated by `python -m workbench paper{' --quick' if quick else ''}` on "
             f"{time.strftime('%Y-%m-%d %H:%M')} ({platform.python_version()}, {platform.machine()}).",
             ""]
    if quick:
        lines += ["**Quick settings** (small HJB grids, coarse hold): numbers are for testing the "
                  "pipeline, not for comparison with the paper.", ""]
    if timings:
        lines += ["Wall times: " + ", ".join(f"{k} {v:.0f} s" for k, v in timings.items()) + ".", ""]
    if t1 is not None:
        lines += ["## Table 1: linear example, mean relative error of v_hat against x'Px", "",
                  "Ours beside the paper's; the projection column is the error of the basis alone "
                  "(reduced ARE, no HJB), the next column the HJB solver's error against that exact "
                  "reduced value." + (" The two 'paper's scheme' columns solve the same HJB with the "
                                      "paper's multilinear interpolation and Euler foot on the same grids."
                                      if variant is not None else ""), "", table1_markdown(t1, variant), "",
                  solver_line(t1), ""]
    if t2 is not None:
        lines += ["## Table 2: Burgers, closed-loop cost of the full model (n = 61) under each feedback", "",
                  "Ours (paper's in parentheses).", "", table2_markdown(t2), "", solver_line(t2),
                  f"Closed loops: Radau, zero-order hold {t2.settings.hold:g}, trapezoidal cost on the output "
                  f"grid {t2.settings.dt:g}; open-loop optimum: Radau collocation (degree "
                  f"{t2.settings.open_loop_degree}) on {t2.settings.intervals} control intervals, Ipopt.", ""]
    if v is not None and t2 is not None:
        lines += ["## Open-loop validation: gap of each feedback to the open-loop optimum", "",
                  validation_markdown(v, t2), ""]
    lines += ["## Discussion", "", discussion(t1, t2, v, variant), ""]
    if figures:
        lines += ["## Figures", ""]
        for f in figures:
            f = pathlib.Path(f)
            lines += [f"![{f.stem}]({f.relative_to(out) if f.is_relative_to(out) else f})", ""]
    lines += ["## Settings", ""]
    for name, res in (("Table 1", t1), ("Table 1, paper's scheme", variant), ("Table 2", t2)):
        if res is not None:
            d = as_dict(res.settings)
            lines += [f"{name}:", "", "```", *(f"{k} = {json.dumps(v)}" for k, v in d.items()), "```", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
