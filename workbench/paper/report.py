"""The paper run's report: our tables beside the paper's, and a discussion computed from them.

Every sentence about our numbers is built from the numbers at hand: a finding that does not
hold is printed as not holding, and an explanation is given only when the numbers support
it (the condition is in the code next to the sentence).
"""

from __future__ import annotations

import pathlib
import platform
import time

import numpy as np

from ..report import (costs_markdown, fmt, gaps_markdown, open_loop_method, references_markdown, settings_lines,
                      values_markdown)
from ..report import _g as g5
from .values import TABLE1 as PAPER1
from .values import TABLE2 as PAPER2

__all__ = ["table1_markdown", "table2_markdown", "validation_markdown", "summary_markdown",
           "write_report", "discussion", "findings1", "findings2", "box_fractions"]


def _paper2() -> dict:
    return {m: v for m, v in PAPER2.items() if m != "LQR"}


def table1_markdown(t1, variant=None, extra=()) -> str:
    """Table 1 by method and l: ours, the paper's, the error split and the oracles
    (``variant``: the paper's-scheme Table 1, two more columns; ``extra``: studies whose
    rows follow each method's, e.g. the polynomial solver at l = 6, 8)."""
    return values_markdown(t1, paper=PAPER1, variant=variant, extra=extra)


def table2_markdown(t2, extra=()) -> str:
    """Table 2: ours (paper's in parentheses; ``extra``: rows and columns beside them, e.g.
    the exact minimizer, the polynomial solver at l = 6, 8), then the reference rows with
    their oracles."""
    return (costs_markdown(t2, paper=_paper2(), extra=extra) + "\n\n"
            + references_markdown(t2, paper_lqr=PAPER2["LQR"]))


def validation_markdown(v, t2) -> str:
    """Gaps (%) of every feedback to the open-loop optimum, with verdicts."""
    return gaps_markdown(t2, v)


def _columns1(t1, extra) -> list:
    """(study, rank) of Table 1's compact columns: the table's ranks, then the extra ranks."""
    cols = [(t1, r) for r in t1.settings.reduction.ranks]
    for e in extra:
        cols += [(e, r) for r in e.settings.reduction.ranks if r not in {c[1] for c in cols}]
    return cols


def summary_markdown(t1=None, t2=None, extra1=(), extra2=()) -> str:
    """Compact tables for the README: ours beside the paper's, with the oracle parts.

    Table 1 cells: ``HJB / projection-only (paper)``; Table 2 cells: ``ours (paper)``;
    ``extra1`` / ``extra2``: studies shown beside them (:func:`table2_markdown`).
    """
    lines = []
    if t1 is not None:
        s, vt = t1.settings.reduction, t1.settings.value_test
        cols = _columns1(t1, extra1)
        main = s.solver
        head = [f"l = {r}" + ("" if e.settings.reduction.solver == main else f" ({e.settings.reduction.solver})")
                for e, r in cols]
        lines += ["Table 1 (linear example): mean relative error of v_hat against x'Px over "
                  f"{vt.vectors} test vectors; each cell is *ours* / *projection only* (reduced ARE, no "
                  "HJB) (*paper*).", "",
                  "| method | " + " | ".join(head) + " |",
                  "|" + "|".join(["---"] * (len(cols) + 1)) + "|"]
        for m in s.methods:
            cells = []
            for e, r in cols:
                if m not in e.settings.reduction.methods:
                    cells.append("")
                    continue
                n = e.entry(m, r).numbers
                theirs = PAPER1[m].get(r)
                cells.append(f"{fmt(n['hjb_error'])} / {fmt(n['projection_error'])}"
                             + (f" ({fmt(theirs)})" if theirs is not None else ""))
            lines.append(f"| {m} | " + " | ".join(cells) + " |")
        lines.append("")
    if t2 is not None:
        n = t2.problem.n
        lines += [f"Table 2 (Burgers, n = {n}): closed-loop cost on [0, {t2.settings.T:g}], *ours* (*paper*).",
                  "", table2_markdown(t2, extra2), ""]
    return "\n".join(lines)


def _all(xs) -> bool:
    xs = list(xs)
    return bool(xs) and all(xs)


def findings1(t1) -> dict:
    """The paper's qualitative Table 1 findings, checked on our numbers.

    Returns a dict of name -> bool: ``adjoint_beats_pod`` (PODadj below POD at every
    l >= 2), ``ricc_beats_pod`` (Ricc below POD at every l), ``ricc_decreasing`` (Ricc's
    error decreases with l), ``bt_worst`` (BT the largest error at every l, as printed in
    the paper), ``projection_dominates`` (projection error above the HJB discretization
    error for every entry).
    """
    s = t1.settings.reduction
    e = {m: t1.column(m, "hjb_error") for m in s.methods}
    ranks = list(s.ranks)
    out = {}
    if "POD" in e and "PODadj" in e:
        out["adjoint_beats_pod"] = _all(a < b for a, b, r in zip(e["PODadj"], e["POD"], ranks) if r >= 2)
    if "POD" in e and "Ricc" in e:
        out["ricc_beats_pod"] = _all(a < b for a, b in zip(e["Ricc"], e["POD"]))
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
    from x01 at l >= 2; ``ricc_adj_beat_pod_l1``: at l = 1 Ricc and PODadj beat POD from
    every state; ``feedback_beats_uncontrolled``; ``bt_worsens``: BT's cost from the first
    state increases with l (the paper's BT row does).
    """
    s = t2.settings
    r = s.reduction
    out = {}
    if "x01" in s.initial_states and t2.has_baseline("LQR"):
        lq = t2.baseline("LQR", "x01").numbers["cost"]
        out["ricc_adj_near_lqr"] = _all(abs(t2.entry(m, k).numbers["cost"]["x01"] / lq - 1) < 0.10
                                        for m in ("Ricc", "PODadj") if m in r.methods for k in r.ranks if k >= 2)
    if 1 in r.ranks and {"Ricc", "PODadj", "POD"} <= set(r.methods):
        out["ricc_adj_beat_pod_l1"] = all(
            t2.entry(m, 1).numbers["cost"][x] <= t2.entry("POD", 1).numbers["cost"][x]
            for m in ("Ricc", "PODadj") for x in s.initial_states)
    if t2.has_baseline("uncontrolled"):
        out["feedback_beats_uncontrolled"] = all(
            t2.entry(m, k).numbers["cost"][x] < t2.baseline("uncontrolled", x).numbers["cost"]
            for m in r.methods for k in r.ranks for x in s.initial_states)
    if "BT" in r.methods and s.initial_states and len(r.ranks) > 1:
        c = t2.costs("BT", s.initial_states[0])
        out["bt_worsens"] = all(b > a for a, b in zip(c, c[1:]))
    return out


def _mean(xs) -> float:
    xs = list(xs)
    return sum(xs) / len(xs)


def _yes(b) -> str:
    return "yes" if b else "no"


def _ranks_text(ranks) -> str:
    return ", ".join(map(str, ranks))


def box_fractions(t1) -> tuple[float, float]:
    """Max and mean of ``|(W'x)_i| / (a |w_i|_1)`` over the value test's states, components,
    methods and ranks (where in the paper's box the test states' reduced coordinates lie),
    from the numbers of Table 1's cases (a case of rank l has l components per state)."""
    s = t1.settings.reduction
    ns = [(k, t1.entry(m, k).numbers) for m in s.methods for k in s.ranks]
    return (max(n["box_fraction_max"] for _, n in ns),
            sum(k * n["box_fraction_mean"] for k, n in ns) / sum(k for k, _ in ns))


def _discussion1(t1, variant) -> list[str]:
    s = t1.settings.reduction
    vt = t1.settings.value_test
    f1 = findings1(t1)
    parts = ["### Table 1\n"]
    worst = max((t1.entry(m, r).numbers["discretization_error"], m, r) for m in s.methods for r in s.ranks)
    split = ("- **Where our error comes from.** Every entry splits into the basis' projection error "
             "(reduced ARE against x'Px, no HJB) and the solver's error (HJB against the reduced ARE). "
             f"The largest solver error of the run is {fmt(worst[0])} ({worst[1]}, l = {worst[2]}); "
             f"the projection error is the larger part of every entry: {_yes(f1['projection_dominates'])}.")
    if f1["projection_dominates"]:
        split += (" Our Table 1 is therefore, to the solver's accuracy, the projection error of each "
                  "basis, a property of the basis alone.")
    parts.append(split)
    if variant is not None:
        fr = box_fractions(t1)
        dv = [variant.entry(m, r).numbers["discretization_error"] for m in s.methods for r in s.ranks]
        pv = {m: variant.column(m, "hjb_error") for m in s.methods}
        above = sum(pv[m][i] > PAPER1[m][r] for m in s.methods for i, r in enumerate(s.ranks) if r in PAPER1[m])
        ours_d = [t1.entry(m, r).numbers["discretization_error"] for m in s.methods for r in s.ranks]
        worse = sum(a > b for a, b in zip(dv, ours_d))
        text = ("- **The paper's solver.** The same HJBs solved with the paper's scheme (multilinear "
                "interpolation, explicit Euler foot: `hjb.GridSettings.paper()`) on the same grids"
                f" have solver errors {fmt(min(dv))} to {fmt(max(dv))} against the "
                f"reduced ARE (larger than ours in {worse} of {len(dv)} entries), and total errors "
                + "; ".join(f"{m} " + ", ".join(fmt(x) for x in pv[m]) for m in s.methods)
                + f" (l = {_ranks_text(s.ranks)}); {above} of {len(dv)} entries exceed the paper's. The test "
                f"vectors' reduced coordinates lie at most {fmt(fr[0], 2)}, on average {fmt(fr[1], 2)}, of the way "
                "to the box's faces (|(W'x)_i| / (a |w_i|_1) over all methods and ranks).")
        if above > len(dv) / 2:
            text += (" The paper does not give its grid or time step; on our grids its scheme is less "
                     "accurate than its own table, so the paper's solver ran on finer grids or differs.")
        parts.append(text)
        clear = [(m, r) for m in s.methods for r in s.ranks
                 if r in PAPER1[m] and PAPER1[m][r] > 2 * t1.entry(m, r).numbers["projection_error"]]
        if clear:
            parts.append(
                "- **Entries above the basis' own error.** Where the paper's entry is more than twice our "
                "projection error (" + "; ".join(
                    f"{m} l = {r}: paper {fmt(PAPER1[m][r])}, projection {fmt(t1.entry(m, r).numbers['projection_error'])}"
                    for m, r in clear) + "), the excess cannot come from the basis: it is the paper's solver "
                "error or a different test set.")
    parts.append(
        f"- **Paper's findings.** POD-adjoint beats POD at every l >= 2: {_yes(f1.get('adjoint_beats_pod'))}; "
        f"Ricc beats POD at every l: {_yes(f1.get('ricc_beats_pod'))}; Ricc's error decreases with l: "
        f"{_yes(f1.get('ricc_decreasing'))}. BT is the worst method at every l, as printed in the paper: "
        f"{_yes(f1.get('bt_worst'))}.")
    if "BT" in s.methods:
        bt = t1.column("BT", "projection_error")
        text = ("- **Balanced truncation.** Our BT is the standard square-root method (two Gramian "
                "factors, S^(-1/2), W'V = I); its projection errors are " + ", ".join(fmt(x) for x in bt)
                + f" for l = {_ranks_text(s.ranks)}, against the paper's "
                + ", ".join(fmt(PAPER1['BT'].get(r)) for r in s.ranks) + ". The paper prints W = Y U_1 S_1^(1/2), "
                "V = Y V_1 S_1^(1/2), which is not biorthogonal (docs/method.md, section 2); we implement the "
                "standard method and did not try the printed one.")
        if "Ricc" in s.methods:
            ricc = t1.column("Ricc", "projection_error")
            close = [r for r, a, b in zip(s.ranks, bt, ricc) if a <= 2 * b]
            text += (f" BT's projection error is within a factor 2 of the Riccati basis' at l = {_ranks_text(close)}."
                     if close else " BT's projection error is more than twice the Riccati basis' at every l.")
        parts.append(text)
    if "POD" in s.methods:
        last = s.ranks[-1]
        pod = t1.entry("POD", last).numbers["hjb_error"]
        others = {m: t1.entry(m, last).numbers["hjb_error"] for m in s.methods if m != "POD"}
        text = (f"- **POD.** POD of the states under u = sin t from the zero state has the error {fmt(pod)} at "
                f"l = {last} (paper: {fmt(PAPER1['POD'].get(last))})")
        if others and pod > max(others.values()):
            text += ", the largest of all methods at that rank: the snapshots follow the input, not the cost."
        else:
            text += ", not the largest at that rank (" + ", ".join(f"{m} {fmt(x)}" for m, x in others.items()) + ")."
        parts.append(text)
    discount = t1.problem.discount
    parts.append(
        f"- **Discount shift.** lambda = {discount:g} here"
        + (", so the paper's ARE shift (A - lambda I instead of A - lambda/2 I) makes no difference for Table 1."
           if discount == 0 else "; we use the shift A - lambda/2 I (docs/method.md, section 1)."))
    parts.append(
        "- **Unstated choices** (the paper leaves them open): the HJB grid and time step (ours: the grids in the "
        "table, the solver's default time step tied to the grid), the test-vector distribution (ours: uniform "
        f"in the cube |x|_inf <= {vt.a:g}, {vt.vectors} vectors, seed {vt.seed}) and the snapshot initial state "
        "(ours: zero). x'Px and the reduced ARE do not depend on the solver.")
    return parts


def _discussion2(t2) -> list[str]:
    s = t2.settings
    r = s.reduction
    states = s.initial_states
    f2 = findings2(t2)
    x0 = t2.problem.initial_states
    parts = ["\n### Table 2\n"]
    lq = {x: t2.baseline("LQR", x).numbers for x in states}
    ol = {x: t2.baseline("open_loop", x).numbers for x in states}
    paired = [x for x in states if x in PAPER2["LQR"]]
    if paired:
        text = ("- **Absolute values.** The held LQR row is " + ", ".join(
            f"{x} {fmt(lq[x]['cost'])} against the paper's {fmt(PAPER2['LQR'][x])} "
            f"(paper / ours = {PAPER2['LQR'][x] / lq[x]['cost']:.3g})" for x in paired) + ". Its oracle, x'Px of "
            "the linearization, is " + ", ".join(
            f"{x} {g5(lq[x]['value'])} (the held cost is {100 * (lq[x]['cost'] / lq[x]['value'] - 1):+.1f} % from it)"
            for x in paired) + ": the held nonlinear closed loop on [0, T] against the infinite-horizon value of "
            "the linearization.")
        if len(paired) >= 2:
            a, b = paired[0], paired[1]
            theirs, ours = PAPER2["LQR"][b] / PAPER2["LQR"][a], lq[b]["cost"] / lq[a]["cost"]
            xa, xb = x0[a], x0[b]
            text += (f" The ratio of the two states' LQR costs is {theirs:.3g} in the paper and {ours:.3g} here "
                     f"(max |{b}| = {np.abs(xb).max():.2g}, sum |{b}| / sum |{a}| = "
                     f"{np.abs(xb).sum() / np.abs(xa).sum():.3g}).")
            if max(theirs, ours) > 2 * min(theirs, ours):
                text += (" A common rescaling of the output or the cost multiplies both costs by the same factor "
                         "and cannot change that ratio, so the paper's initial states or its output differ from "
                         "the printed ones; we did not tune anything to match, compare the rows relative to each "
                         "other and to the LQR and open-loop rows.")
        parts.append(text)
    if "x01" in states and t2.has_baseline("LQR_snapped"):
        x = "x01"
        sn = t2.baseline("LQR_snapped", x).numbers["cost"]
        hj = [t2.entry(m, k).numbers["cost"][x] for m in r.methods for k in r.ranks if k >= 2]
        gap_h = 100 * (_mean(hj) / ol[x]["cost"] - 1)
        gap_s = 100 * (sn / ol[x]["cost"] - 1)
        lo, hi, count = r.controls[0]
        text = (f"- **The control set from {x}.** From {x} the HJB feedbacks at l >= 2 cost {fmt(min(hj))} to "
                f"{fmt(max(hj))}, on average {gap_h:+.1f} % from the open-loop optimum {fmt(ol[x]['cost'])}; the "
                f"LQR law costs {fmt(lq[x]['cost'])} (|u| <= {lq[x]['max_control']:.2g}) and, rounded to the same "
                f"{count} controls (spacing {(hi - lo) / (count - 1):g}), {fmt(sn)} ({gap_s:+.1f} %).")
        if gap_h > 0 and gap_s >= 0.5 * gap_h:
            text += (" The rounded LQR law is as far from the optimum as the HJB feedbacks: the gap comes "
                     "from the discrete control set, not from the reduction or the HJB solver.")
        parts.append(text)
    for x in states:
        if x in lq and not lq[x]["bounded"] and lq[x]["cost"] < ol[x]["cost"]:
            hj2 = [t2.entry(m, k).numbers["cost"][x] for m in r.methods for k in r.ranks if k >= 2]
            parts.append(
                f"- **Bounded against unbounded control ({x}).** From {x} the LQR control reaches |u| = "
                f"{lq[x]['max_control']:.3g}, outside the control bounds; its cost {fmt(lq[x]['cost'])} is below "
                f"the bounded open-loop optimum {fmt(ol[x]['cost'])}, which is no contradiction: the LQR row "
                "solves the problem without bounds. The bounded HJB feedbacks at l >= 2 "
                f"({fmt(min(hj2))} to {fmt(max(hj2))}) are within {100 * (max(hj2) / ol[x]['cost'] - 1):.2f} % of "
                "the optimum.")
    text = (
        "- **Paper's findings.** HJB-Ricc and HJB-PODadj within 10 % of LQR from x01 for l >= 2: "
        f"{_yes(f2.get('ricc_adj_near_lqr'))}; at l = 1 Ricc and PODadj beat POD from every state: "
        f"{_yes(f2.get('ricc_adj_beat_pod_l1'))}; every feedback beats the uncontrolled system: "
        f"{_yes(f2.get('feedback_beats_uncontrolled'))}.")
    if "bt_worsens" in f2:
        x = states[0]
        theirs = PAPER2.get("BT", {}).get(x, {})
        text += (f" The paper's BT row from {x} goes from {fmt(theirs.get(r.ranks[0]))} at l = {r.ranks[0]} to "
                 f"{fmt(theirs.get(r.ranks[-1]))} at l = {r.ranks[-1]}; ours increases with l at every step: "
                 f"{_yes(f2['bt_worsens'])}.")
    if len([k for k in r.ranks if k >= 2]) and states:
        x = states[0]
        c2 = [t2.entry(m, k).numbers["cost"][x] for m in r.methods for k in r.ranks if k >= 2]
        text += (f" At l >= 2 all methods' costs from {x} lie within {100 * (max(c2) / min(c2) - 1):.2f} % of "
                 "each other.")
    parts.append(text)
    outside = max(max(t2.entry(m, k).numbers["outside"].values()) for m in r.methods for k in r.ranks)
    parts.append(
        "- **Unstated choices**: the Burgers stencil (ours: conservative central differences of w^2/2, "
        "`problems.burgers(stencil=...)`), the HJB box (ours: `box='trajectories'`, the box around W'y(t) of "
        f"the uncontrolled and LQR runs from the initial states, widened by {r.box_margin:g} of its width per "
        f"side; along the closed loops W'x left it in at most {100 * outside:.1f} % of the samples, where the "
        "gradient of the nearest box point is used), grid and time step, and the zero-order hold of the "
        f"discontinuous feedback in the cost simulation (ours: {s.hold:g}, so the open-loop problem has "
        f"{s.intervals} intervals and every held feedback is feasible for it).")
    return parts


def _spaces(result) -> str:
    """The polynomial spaces of a study per rank (from its first method's numbers)."""
    r = result.settings.reduction
    out = []
    for k in r.ranks:
        n = result.entry(r.methods[0], k).numbers
        out.append(f"l = {k}: {n['index_set']} degree {n['degree']}, K = {n['basis_size']}")
    return "; ".join(out)


def _discussion1_beside(t1, extra) -> list[str]:
    """Table 1's polynomial columns: the HJB error against the projection-only error."""
    parts = []
    for e in extra:
        r = e.settings.reduction
        if r.solver != "polynomial":
            continue
        ns = {(m, k): e.entry(m, k).numbers for m in r.methods for k in r.ranks}
        diff = {key: abs(n["hjb_error"] - n["projection_error"]) for key, n in ns.items()}
        (wm, wk), worst = max(diff.items(), key=lambda kv: kv[1])
        within = sum(d <= 0.005 for d in diff.values())
        conv = sum(bool(n["converged"]) for n in ns.values())
        secs = [n["hjb_seconds"] for n in ns.values()]
        text = (f"- **Beyond the grid.** The polynomial solver (`solver='polynomial'`, {r.minimizer} minimizer; "
                f"{_spaces(e)}) extends Table 1 to l = {_ranks_text(r.ranks)}: the HJB error against x'Px differs "
                f"from the projection-only error by at most {fmt(worst)} ({wm}, l = {wk}); {within} of {len(diff)} "
                f"entries are within 0.005 of it; {conv} of {len(ns)} solves converged, in {min(secs):.0f} to "
                f"{max(secs):.0f} s each.")
        if within == len(diff):
            text += " Table 1 stays the projection error of each basis beyond the grid's ranks."
        if "Ricc" in r.methods:
            text += (" The Riccati basis' projection error is "
                     + ", ".join(f"{fmt(ns[('Ricc', k)]['projection_error'])} at l = {k}" for k in r.ranks) + ".")
        parts.append(text)
    return parts


def _pct(cost: float, optimum: float) -> float:
    return 100 * (cost / optimum - 1)


def _span(xs) -> str:
    """``'+0.05 %'`` or ``'+0.01 to +0.05 %'`` (one number when both ends print alike)."""
    xs = list(xs)
    a, b = f"{min(xs):+.2f}", f"{max(xs):+.2f}"
    return f"{a} %" if a == b else f"{a} to {b} %"


def _discussion2_beside(t2, extra) -> list[str]:
    """Table 2's exact-minimizer rows and polynomial columns: their gaps to the optimum."""
    s = t2.settings
    states = s.initial_states
    if not extra or not t2.has_baseline("open_loop"):
        return []
    ol = {x: t2.baseline("open_loop", x).numbers["cost"] for x in states}
    lo, hi, count = s.reduction.controls[0]
    parts = []
    for e in extra:
        r = e.settings.reduction
        same = r.solver == s.reduction.solver
        ranks = [k for k in r.ranks if k >= 2] or list(r.ranks)
        gaps = {(m, x): [_pct(e.entry(m, k).numbers["cost"][x], ol[x]) for k in ranks]
                for m in r.methods for x in states}
        if r.minimizer == "exact" and same:
            text = (f"- **The exact minimizer.** With `minimizer='exact'` the feedback takes the exact argmin of the "
                    f"Hamiltonian over [{lo:g}, {hi:g}] instead of the {count} values"
                    + (" (from the same HJB solutions: the grid solver minimizes over the set)"
                       if r.solver == "grid" else "") + f". At l >= 2 the gaps to the open-loop optimum are "
                    + "; ".join(f"HJB {m} " + ", ".join(
                        f"{x} {_span(gaps[(m, x)])} (with the control set "
                        f"{_span(_pct(t2.entry(m, k).numbers['cost'][x], ol[x]) for k in ranks)})" for x in states)
                        for m in r.methods) + ".")
            if "Ricc" in r.methods and 4 in r.ranks:
                g4 = {x: _pct(e.entry("Ricc", 4).numbers["cost"][x], ol[x]) for x in states}
                text += (" Ricc at l = 4: " + ", ".join(f"{x} {g:+.3f} %" for x, g in g4.items())
                         + f"; within 0.5 % of the optimum from every initial state: "
                         f"{_yes(all(abs(g) <= 0.5 for g in g4.values()))}.")
            x = states[0]
            ge = _mean(g for m in r.methods for g in gaps[(m, x)])
            gs = _mean(_pct(t2.entry(m, k).numbers["cost"][x], ol[x]) for m in r.methods for k in ranks)
            if gs > 0 and ge < 0.25 * gs:
                text += (f" From {x} the exact argmin removes {100 * (1 - ge / gs):.0f} % of the discrete feedbacks' "
                         "mean gap: that gap is the control set's.")
            parts.append(text)
        elif r.solver == "polynomial" and not same:
            text = (f"- **Beyond the grid ({r.minimizer} minimizer).** The polynomial solver ({_spaces(e)}) at "
                    f"l = {_ranks_text(r.ranks)}: gaps to the open-loop optimum "
                    + "; ".join(f"HJB {m} " + ", ".join(f"{x} {_span(gaps[(m, x)])}" for x in states)
                                for m in r.methods) + ".")
            conv = sum(bool(e.entry(m, k).numbers["converged"]) for m in r.methods for k in r.ranks)
            text += f" {conv} of {len(r.methods) * len(r.ranks)} solves converged."
            if r.minimizer == "exact" and "Ricc" in r.methods and 6 in r.ranks:
                g6 = {x: _pct(e.entry("Ricc", 6).numbers["cost"][x], ol[x]) for x in states}
                text += (" Ricc at l = 6: " + ", ".join(f"{x} {g:+.3f} %" for x, g in g6.items())
                         + f"; within 0.5 % from every initial state: {_yes(all(abs(g) <= 0.5 for g in g6.values()))}.")
            parts.append(text)
    return parts


def discussion(t1, t2, v, variant=None, extra1=(), extra2=()) -> str:
    """The report's discussion of every difference from the paper, from our numbers.

    ``variant``: Table 1 computed with the paper's HJB scheme (multilinear interpolation,
    explicit Euler foot) on the same grids, if it was run. ``extra1``, ``extra2``: the
    studies shown beside Table 1 and Table 2.
    """
    parts = []
    if t1 is not None:
        parts += _discussion1(t1, variant) + _discussion1_beside(t1, extra1)
    if t2 is not None:
        parts += _discussion2(t2) + _discussion2_beside(t2, extra2)
    if v is not None and v.gaps:
        n_ok = sum(g.verdict == "ok" for g in v.gaps)
        parts.append("\n### Open-loop validation\n")
        parts.append(
            f"- {n_ok} of {len(v.gaps)} feedback runs cost at least the open-loop optimum within tolerance; "
            f"{len(v.bugs)} beat it by more than the tolerance (flagged as bugs above); "
            f"{sum(g.verdict == 'unbounded' for g in v.gaps)} use controls outside the bounds and are not "
            "comparable.")
    return "\n".join(p for p in parts if p)


def solver_line(result) -> str:
    """One sentence on the HJB solves of a study: scheme or space, convergence, time steps."""
    ns = [r.numbers for r in result.results]
    first = ns[0]
    conv = sum(bool(n["converged"]) for n in ns)
    r = result.settings.reduction
    if r.solver == "polynomial":
        return (f"HJB solves: solver 'polynomial' (policy iteration, least-squares collocation at "
                f"{first['points'] / first['basis_size']:.0f} {first['sampling']} points per basis function, "
                f"{first['minimizer']} minimizer; {_spaces(result)}); {conv} of {len(ns)} converged; largest "
                f"condition estimate {max(n['condition'] for n in ns):.1e}; feedback: {r.minimizer} minimizer.")
    dts = [n["hjb_dt"] for n in ns]
    return (f"HJB solves: solver '{r.solver}' ({first['method']} iteration, {first['interpolation']} "
            f"interpolation, {first['scheme']} foot, time step tied to the grid: {min(dts):.2g} to "
            f"{max(dts):.2g}); {conv} of {len(ns)} converged; grids per l: "
            + ", ".join(f"l = {k}: {e.nodes}^{k}" for k, e in r.hjb if k in r.ranks) + "."
            + ("" if r.minimizer == "set" else f" Feedback: {r.minimizer} minimizer."))


def _beside_lines(extra) -> list[str]:
    out = []
    for e in extra:
        r = e.settings.reduction
        out.append(f"Beside it, {', '.join(r.methods)} at l = {_ranks_text(r.ranks)} ({r.solver} solver, "
                   f"{r.minimizer} minimizer): " + solver_line(e))
    return out


def write_report(out: pathlib.Path, *, t1=None, t2=None, v=None, variant=None, figures=(),
                 timings=None, quick: bool = False, extra1=(), extra2=(), command: str = "") -> pathlib.Path:
    """Write ``out/report.md`` with the tables, figures, settings and discussion
    (``extra1``, ``extra2``: the studies shown beside Table 1 and Table 2; ``command``: the
    command line that made it)."""
    out = pathlib.Path(out)
    command = command or f"python -m workbench paper{' --quick' if quick else ''}"
    lines = ["# Reproduction of Alla, Schmidt, Haasdonk: MOR + HJB feedback control",
             "",
             f"Generated by `{command}` on "
             f"{time.strftime('%Y-%m-%d %H:%M')} ({platform.python_version()}, {platform.machine()}).",
             ""]
    if quick:
        lines += ["**Quick settings** (small HJB grids, coarse hold): numbers are for testing the "
                  "pipeline, not for comparison with the paper.", ""]
    if timings:
        lines += ["Wall times: " + ", ".join(f"{k} {x:.0f} s" for k, x in timings.items()) + ".", ""]
    if t1 is not None:
        lines += ["## Table 1: linear example, mean relative error of v_hat against x'Px", "",
                  "Ours beside the paper's; the projection column is the error of the basis alone "
                  "(reduced ARE, no HJB), the next column the HJB solver's error against that exact "
                  "reduced value." + (" The two 'paper's scheme' columns solve the same HJB with the "
                                      "paper's multilinear interpolation and Euler foot on the same grids."
                                      if variant is not None else "")
                  + (" Rows marked with a solver's name come from that solver (beyond the grid's ranks)."
                     if extra1 else ""), "", table1_markdown(t1, variant, extra1), "",
                  solver_line(t1), *_beside_lines(extra1), ""]
    if t2 is not None:
        s = t2.settings
        lines += [f"## Table 2: Burgers, closed-loop cost of the full model (n = {t2.problem.n}) "
                  "under each feedback", "",
                  "Ours (paper's in parentheses)."
                  + (" Rows 'exact minimizer': the feedback's exact argmin over the control set's interval "
                     "instead of its discrete values; columns marked with a solver's name come from that "
                     "solver." if extra2 else ""), "", table2_markdown(t2, extra2), "", solver_line(t2),
                  *_beside_lines(extra2),
                  f"Closed loops: {s.integrator}, zero-order hold {s.hold:g}, trapezoidal cost on the output "
                  f"grid {s.dt:g}; open-loop optimum: {open_loop_method(s)}.", ""]
    if v is not None and t2 is not None and v.gaps:
        lines += ["## Open-loop validation: gap of each feedback to the open-loop optimum", "",
                  validation_markdown(v, t2), ""]
    lines += ["## Discussion", "", discussion(t1, t2, v, variant, extra1, extra2), ""]
    if figures:
        lines += ["## Figures", ""]
        for f in figures:
            f = pathlib.Path(f)
            lines += [f"![{f.stem}]({f.relative_to(out) if f.is_relative_to(out) else f})", ""]
    lines += ["## Settings", ""]
    named = [("Table 1", t1), ("Table 1, paper's scheme", variant)] + [
        (f"Beside Table 1 ({e.settings.reduction.solver}, {e.settings.reduction.minimizer})", e) for e in extra1] + [
        ("Table 2", t2)] + [
        (f"Beside Table 2 ({e.settings.reduction.solver}, {e.settings.reduction.minimizer})", e) for e in extra2]
    for name, res in named:
        if res is not None:
            lines += [f"{name}:", "", *settings_lines(res), ""]
    path = out / "report.md"
    from problems import replace_text

    replace_text(path, "\n".join(lines))
    return path
