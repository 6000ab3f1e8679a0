"""Markdown report of a study: tables from the data, and sentences computed from them.

Every sentence about the numbers is built from the numbers at hand (:func:`findings`), so
a statement that is false for a run is never printed: a property that does not hold is
reported as not holding.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import platform
import time
from collections.abc import Mapping, Sequence
from typing import Any

from .feedback import OUTSIDE_WARNING
from .settings import as_dict

__all__ = ["costs_markdown", "references_markdown", "gaps_markdown", "values_markdown",
           "findings", "cause", "study_markdown", "write_study_report", "fmt", "row_label", "discretization"]


def fmt(x: Any, digits: int = 4) -> str:
    """A number for a table: fixed digits, or scientific below 1e-3; ``-`` for None."""
    if x is None:
        return "-"
    if isinstance(x, float) and not math.isfinite(x):
        return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    return f"{x:.{digits}f}" if abs(x) >= 1e-3 or x == 0 else f"{x:.2e}"


def _g(x: Any, digits: int = 5) -> str:
    return "-" if x is None else f"{x:.{digits}g}"


def _table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(head)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def open_loop_method(settings) -> str:
    """One sentence fragment: how the study's open-loop optimum is computed."""
    ol = settings.open_loop
    form = ol.formulation
    if form == "shooting":
        return (f"single shooting (ROS34PW2, exact discrete adjoint, L-BFGS-B) on "
                f"{settings.intervals} control intervals")
    text = (f"Radau collocation (degree {ol.degree}, {ol.elements} "
            f"element(s) per interval) on {settings.intervals} control intervals, Ipopt")
    if form == "collocation":
        return text
    from .openloop import AUTO_SHOOTING_ABOVE_N

    return text + f" (single shooting instead for n > {AUTO_SHOOTING_ABOVE_N})"


def _optimizer(numbers: Mapping) -> str:
    return "L-BFGS-B" if numbers.get("formulation") == "shooting" else "Ipopt"


def row_label(minimizer: str, method: str) -> str:
    """``'HJB Ricc'``, or ``'HJB Ricc, exact minimizer'``."""
    return f"HJB {method}" + (", exact minimizer" if minimizer == "exact" else "")


def costs_markdown(result, paper: Mapping | None = None, extra: Sequence = ()) -> str:
    """Closed-loop cost of each HJB feedback by initial state and rank.

    ``paper``: numbers to show in parentheses, ``{method: {state: {rank: value}}}`` (in the
    rows with the discrete minimizer, where it has a number). ``extra``: more studies of the
    same problem and initial states shown in the same table (e.g. the exact minimizer, the
    polynomial solver at other ranks): a method's rows with the same minimizer are merged, a
    minimizer other than the first study's gets its own row, and the ranks of a solver other
    than the first study's get their own columns (marked with the solver's name); a cell
    that two studies have is the first one's.
    """
    results = (result, *extra)
    states = result.settings.initial_states
    main = result.settings.reduction.solver
    cols = sorted({(r, res.settings.reduction.solver_at(r).solver) for res in results
                   for r in res.settings.reduction.ranks}, key=lambda c: (c[0], c[1] != main))
    rows: dict = {}
    for res in results:
        red = res.settings.reduction
        for m in red.methods:
            for r in red.ranks:
                entry = red.solver_at(r)
                cells = rows.setdefault((m, entry.minimizer), {})
                for x in states:
                    cells.setdefault((x, r, entry.solver), res.entry(m, r).numbers["cost"][x])
    methods = list(dict.fromkeys(m for m, _ in rows))
    out = []
    for m in methods:
        for mz in ("set", "exact"):
            if (m, mz) not in rows:
                continue
            cells = rows[(m, mz)]
            line = []
            for x in states:
                for r, solver in cols:
                    c = cells.get((x, r, solver))
                    cell = "" if c is None else fmt(c)
                    theirs = paper.get(m, {}).get(x, {}).get(r) if paper is not None and mz == "set" else None
                    if theirs is not None and solver == main and c is not None:
                        cell += f" ({fmt(theirs)})"
                    line.append(cell)
            out.append([row_label(mz, m)] + line)
    head = ["feedback"] + [f"{x}, l={r}" + (f" ({solver})" if solver != main else "")
                           for x in states for r, solver in cols]
    return _table(head, out)


def references_markdown(result, paper_lqr: Mapping | None = None) -> str:
    """The reference rows with their oracles: LQR (``x'Px``, continuous cost, max |u|),
    LQR snapped to the control set, no control, the open-loop optimum (the optimizer's objective)."""
    s = result.settings
    states = s.initial_states
    rows = []
    if result.has_baseline("LQR"):
        lq = {x: result.baseline("LQR", x).numbers for x in states}
        cells = [fmt(lq[x]["cost"]) + (f" ({fmt(paper_lqr.get(x))})" if paper_lqr else "") for x in states]
        rows.append(["LQR (full order, unbounded, held)"] + cells + [
            "x'Px of the linearization: " + ", ".join(f"{x} {_g(lq[x]['value'])}" for x in states)
            + "; continuous (no hold): " + ", ".join(f"{x} {_g(lq[x]['cost_continuous'])}" for x in states)
            + "; max \\|u\\|: " + ", ".join(f"{x} {lq[x]['max_control']:.3g}" for x in states)])
    if result.has_baseline("LQR_snapped"):
        sn = {x: result.baseline("LQR_snapped", x).numbers for x in states}
        ctl = "; ".join(f"[{lo:g}, {hi:g}] ({k} values)" for lo, hi, k in s.reduction.controls)
        rows.append(["LQR snapped to the control set (held)"] + [fmt(sn[x]["cost"]) for x in states]
                    + [f"-K x rounded to the nearest control of {ctl}: what the discrete set alone costs"])
    if result.has_baseline("uncontrolled"):
        rows.append(["uncontrolled"] + [fmt(result.baseline("uncontrolled", x).numbers["cost"]) for x in states]
                    + ["u = 0"])
    if result.has_baseline("open_loop"):
        ol = {x: result.baseline("open_loop", x).numbers for x in states}
        rows.append(["open-loop optimum (bounded)"] + [fmt(ol[x]["cost"]) for x in states] + [
            "objective: " + ", ".join(f"{x} {_g(ol[x]['objective'], 6)} ({_optimizer(ol[x])} "
                                      f"{ol[x]['status']}, {ol[x]['iterations']} it.)" for x in states)])
    if not rows:
        return ""
    return _table(["reference"] + list(states) + ["oracle / notes"], rows)


def gaps_markdown(result, v=None) -> str:
    """Gap (%) of every feedback to the open-loop optimum, with verdicts (empty without an
    open-loop reference)."""
    v = result.gaps if v is None else v
    if not v.gaps:
        return ""
    states = result.settings.initial_states
    by = {(g.name, g.state): g for g in v.gaps}
    names = list(dict.fromkeys(g.name for g in v.gaps))
    rows = []
    for name in names:
        gs = [by[(name, x)] for x in states]
        rows.append([name] + [f"{100 * g.gap:+.3f}" for g in gs] + [", ".join(sorted({g.verdict for g in gs}))])
    lines = [_table(["feedback"] + [f"{x} gap [%]" for x in states] + ["verdict"], rows), ""]
    tol = ", ".join(f"{x} {100 * by[(names[0], x)].tolerance:.3f} %" for x in states)
    lines.append(f"Tolerance (rtol + \\|optimizer's objective - re-simulated optimum\\| / optimum): {tol}. "
                 f"Flagged as bugs: {len(v.bugs)}.")
    lines += [f"- {g.message}" for g in v.gaps if g.verdict in ("bug", "unbounded", "no optimum")]
    return "\n".join(lines)


def discretization(numbers: Mapping) -> str:
    """The HJB discretization of a case's numbers: ``'13x13'`` (grid nodes) or
    ``'total deg 8, K = 3002'`` (polynomial space)."""
    if "degree" in numbers:
        return f"{numbers['index_set']} deg {numbers['degree']}, K = {numbers['basis_size']}"
    return "x".join(map(str, numbers["grid_shape"]))


def values_markdown(result, paper: Mapping | None = None, variant=None, extra: Sequence = ()) -> str:
    """Value-function errors against ``x'Px`` by method and rank, split into the basis'
    projection error and the solver's error (needs a value test).

    ``variant``: the same study with other HJB options, two more columns. ``extra``: more
    studies (e.g. the polynomial solver at higher ranks) whose rows follow each method's.
    """
    s = result.settings
    if s.value_test is None:
        return ""
    head = ["method", "l", "v_hat vs x'Px"] + (["paper"] if paper is not None else []) + [
        "projection: reduced ARE vs x'Px", "HJB vs reduced ARE"]
    if variant is not None:
        head += ["paper's scheme: v_hat vs x'Px", "paper's scheme: HJB vs reduced ARE"]
    head += ["mean x'Px (oracle)", "mean reduced-ARE value", "HJB discretization", "dt", "iterations",
             "HJB time [s]"]
    rows = []
    for m in s.reduction.methods:
        entries = [(result, r) for r in s.reduction.ranks] + [
            (x, r) for x in extra if m in x.settings.reduction.methods for r in x.settings.reduction.ranks]
        for res, r in entries:
            n = res.entry(m, r).numbers
            solver = res.settings.reduction.solver
            row = [m, str(r) + ("" if solver == s.reduction.solver else f" ({solver})"), fmt(n["hjb_error"])]
            if paper is not None:
                row.append(fmt(paper.get(m, {}).get(r)))
            row += [fmt(n["projection_error"]), fmt(n["discretization_error"])]
            if variant is not None:
                vn = variant.entry(m, r).numbers if res is result else None
                row += [fmt(vn["hjb_error"]), fmt(vn["discretization_error"])] if vn else ["-", "-"]
            row += [_g(n["mean_exact_value"]), _g(n["mean_reduced_value"]), discretization(n),
                    f"{n['hjb_dt']:.2g}" if "hjb_dt" in n else "-",
                    f"{n['iterations']}" + ("" if n["converged"] else " (not converged)"),
                    f"{n['hjb_seconds']:.1f}"]
            rows.append(row)
    return _table(head, rows)


def _list(items: Sequence[str]) -> str:
    items = list(items)
    if len(items) <= 2:
        return " and ".join(items)
    return ", ".join(items[:-1]) + " and " + items[-1]




#: A full closed loop that costs this much more (relative) than the same feedback on the
#: reduced model is "far above the reduced prediction" (its cause is reported too).
PREDICTION_GAP = 0.2


def cause(numbers: Mapping, state: str, free: float) -> str | None:
    """Why an HJB feedback's full closed loop from ``state`` costs what it does, from the
    numbers of :func:`workbench.cases.run_case` (None without them); ``free`` is the full
    model's cost without control.

    The reference is the reduced LQR law snapped to the control set in the same coordinates
    (``s`` on the full model, ``q`` on the reduced one). If ``A - B K_l W'`` is less stable
    than the full LQR's closed loop and not below discount/2, the basis does not stabilize the
    full model; if ``s`` is no less than no control, the coordinates and control set cannot
    beat it with that law. Else the feedback's excess over the law on the full model, ``c -
    s``, splits exactly into the reduced HJB solution's part ``r - q`` (on the reduced model)
    and the reduction error ``(c - r) - (s - q)`` (the full model ranks the two laws otherwise
    than the reduced one); the larger part is named.
    """
    if "reduced_cost" not in numbers:
        return None
    c, r = numbers["cost"][state], numbers["reduced_cost"][state]
    q, v = numbers["reduced_snapped_lqr_l"][state], numbers["predicted_value"][state]
    s, e0 = numbers["snapped_lqr_l"][state], numbers["initial_projection_error"][state]
    a, a_full, half = numbers.get("abscissa"), numbers.get("abscissa_full_lqr"), numbers["half_discount"]
    if a is not None and not math.isfinite(a_full):
        a_full = -math.inf  # no full LQR: any abscissa >= discount/2 is the basis'
    same = a is not None and math.isfinite(a_full) and abs(a - a_full) <= 1e-6 * max(1.0, abs(a_full))
    lead = []
    if a is not None and a >= half and a > a_full and not same:
        lead.append(f"A - B K_l W' (the full linearization under the reduced LQR law) has spectral abscissa "
                    f"{a:+.3g}, " + (f"above the full LQR's {a_full:+.3g} and" if math.isfinite(a_full)
                                     else "no full LQR to compare with, at or above")
                    + f" discount/2 = {half:g}: the basis "
                    "does not stabilize the full model")
    if not s < free:
        lead.append(f"even the reduced LQR law snapped to the control set costs {fmt(s)} in these "
                    f"coordinates, no less than no control ({fmt(free)}): the basis and control set")
    if not math.isfinite(r):  # the feedback's own reduced closed loop failed: nothing to split
        return "; ".join(lead + [f"it costs {fmt(c)}; on the reduced model its closed loop failed (no "
                                 f"finite cost), so its excess cannot be split into reduction error "
                                 f"and HJB solution"]) + f" (|x0 - V W'x0| / |x0| = {e0:.2f})"
    if not (math.isfinite(s) and math.isfinite(q)):  # no reduced LQR law to compare with
        return (f"the reduced model predicts {fmt(r)} (V_l(W'x0) = {fmt(v)}) but the full closed loop "
                f"costs {fmt(c)} (reduction error along the closed loop, {c - r:+.3f}; "
                f"|x0 - V W'x0| / |x0| = {e0:.2f}; no reduced LQR law: "
                f"{numbers.get('reduced_lqr_error', 'its cost is nan')})")
    hjb, red = r - q, (c - r) - (s - q)
    conv = "" if numbers.get("converged", True) else ", not converged"
    split = (f"it costs {fmt(c)}, {c - s:+.3f} against the reduced LQR law snapped to the control set in "
             f"the same coordinates ({fmt(s)}); of that {red:+.3f} is the reduction error along the closed "
             f"loops (on the reduced model the feedback costs {fmt(r)} and that law {fmt(q)}) and "
             f"{hjb:+.3f} the reduced HJB solution's (V_l(W'x0) = {fmt(v)}{conv})")
    if not lead:
        main = "the reduction error" if red >= hjb else "the reduced HJB solution"
        lead.append(f"mainly {main}: {split}")
    else:
        lead.append(split)
    notes = [f"|x0 - V W'x0| / |x0| = {e0:.2f}"]
    if a is not None and not (a >= half and a > a_full and not same):
        notes.append(f"A - B K_l W' has spectral abscissa {a:+.3g}"
                     + (", the full LQR's" if same else f" (full LQR {a_full:+.3g})"))
    return "; ".join(lead) + f" ({'; '.join(notes)})"


def findings(result) -> list[str]:
    """Sentences about a study's numbers, each computed from them.

    Covers the cheapest HJB feedback per initial state and its distance to the open-loop
    optimum and the LQR law, how many feedbacks beat no control, which methods' costs fall
    with the rank, the HJB convergence, the box, failed simulations and the verdicts.
    """
    s = result.settings
    methods, ranks, states = s.reduction.methods, s.reduction.ranks, s.initial_states
    out = []
    hjb = {(m, r): result.entry(m, r).numbers for m in methods for r in ranks}
    for x in states:
        costs = {(m, r): n["cost"][x] for (m, r), n in hjb.items() if math.isfinite(n["cost"][x])}
        if not costs:
            out.append(f"From {x} every HJB closed loop failed (no finite cost).")
            continue
        (bm, br), best = min(costs.items(), key=lambda kv: kv[1])
        worst_key, worst = max(costs.items(), key=lambda kv: kv[1])
        text = (f"From {x} the cheapest HJB feedback is {bm} l={br} with cost {fmt(best)} "
                f"(the most expensive: {worst_key[0]} l={worst_key[1]}, {fmt(worst)})")
        if result.has_baseline("open_loop"):
            ol = result.baseline("open_loop", x).numbers["cost"]
            if math.isfinite(ol) and ol != 0:
                text += f"; it is {100 * (best / ol - 1):+.2f} % from the open-loop optimum {fmt(ol)}"
        if result.has_baseline("LQR"):
            lq = result.baseline("LQR", x).numbers
            rel = "below" if best < lq["cost"] else "above"
            text += (f"; {rel} the held LQR law ({fmt(lq['cost'])}, whose control reaches "
                     f"|u| = {lq['max_control']:.3g}"
                     + (", outside the bounds" if not lq["bounded"] else "") + ")")
        out.append(text + ".")
        if result.has_baseline("uncontrolled"):
            free = result.baseline("uncontrolled", x).numbers["cost"]
            beat = sum(c < free for c in costs.values())
            worse = [f"{m} l={r}" for (m, r), c in costs.items() if not c < free]
            out.append(f"From {x}, {beat} of {len(hjb)} HJB feedbacks cost less than no control ({fmt(free)})"
                       + (f"; {_list(worse)} cost as much or more than no control." if worse else "."))
            for (m, r), n in hjb.items():
                c = n["cost"][x]
                far = "reduced_cost" in n and c > (1 + PREDICTION_GAP) * n["reduced_cost"][x]
                why = cause(n, x, free) if math.isfinite(c) and (not c < free or far) else None
                if why is not None:
                    head = "costs as much or more than no control" if not c < free else (
                        f"costs {fmt(c)}, more than {100 * PREDICTION_GAP:.0f} % above the reduced prediction")
                    out.append(f"Why {m} l={r} from {x} {head}: {why}.")
    if len(ranks) > 1 and states:
        falling = [m for m in methods
                   if all(all(math.isfinite(c) for c in result.costs(m, x))
                          and all(b <= a * (1 + 1e-9) for a, b in zip(result.costs(m, x), result.costs(m, x)[1:]))
                          for x in states)]
        rest = [m for m in methods if m not in falling]
        if falling:
            out.append(f"The costs do not increase with the rank, from every initial state, for "
                       f"{_list(falling)}" + (f"; they do somewhere for {_list(rest)}." if rest else "."))
        else:
            out.append(f"For every method the cost increases with the rank somewhere ({_list(rest)}).")
    conv = [k for k, n in hjb.items() if n["converged"]]
    text = f"{len(conv)} of {len(hjb)} HJB solves converged"
    missed = [f"{m} l={r}" for (m, r), n in hjb.items() if not n["converged"]]
    out.append(text + (f" (not: {_list(missed)})." if missed else "."))
    if states:
        (om, orr, ox), worst_out = max((((m, r, x), n["outside"][x]) for (m, r), n in hjb.items() for x in states),
                                       key=lambda kv: kv[1])
        out.append(f"Along the closed loops the reduced coordinates W'x left the HJB box in at most "
                   f"{100 * worst_out:.1f} % of the held samples ({om} l={orr} from {ox}); outside the box the "
                   "gradient at the nearest box point is used.")
        grew = [f"{m} l={r} ({' -> '.join(f'{100 * o:.0f} %' for o in n['outside_rounds'])})"
                for (m, r), n in hjb.items() if n.get("outside_rounds")]
        if grew:
            out.append(f"The HJB box grew where the closed loops left it (box_growth; the largest share of "
                       f"held samples outside, per round): {_list(grew)}.")
        far = [f"{m} l={r} from {x} ({100 * n['outside'][x]:.0f} %)" for (m, r), n in hjb.items()
               for x in states if n["outside"][x] > OUTSIDE_WARNING]
        if far:
            out.append(f"Warning: more than {100 * OUTSIDE_WARNING:.0f} % of the held samples lie outside the "
                       f"HJB box for {_list(far)}: there the feedback extrapolates the value function "
                       "from the box's boundary, and its cost says little about the HJB solution; grow "
                       "the box (more box_growth rounds, a larger box_margin, or box='trajectories' "
                       "over longer runs).")
        failed = [f"{m} l={r} from {x}" for (m, r), n in hjb.items() for x in states
                  if not math.isfinite(n["cost"][x])]
        if failed:
            out.append(f"Closed loops whose simulation failed (cost nan): {_list(failed)}.")
    v = result.gaps
    if v.gaps:
        counts = {k: sum(g.verdict == k for g in v.gaps) for k in ("ok", "bug", "unbounded", "no optimum")}
        text = (f"Of {len(v.gaps)} feedback runs, {counts['ok']} cost at least the open-loop optimum within "
                f"tolerance, {counts['bug']} beat it by more than the tolerance (flagged as bugs)")
        if counts["unbounded"]:
            text += f", {counts['unbounded']} use controls outside the bounds (not comparable)"
        if counts["no optimum"]:
            text += f", {counts['no optimum']} have no optimum to compare with (the open-loop solve failed)"
        out.append(text + ".")
        out += [note[0].upper() + note[1:] + "." for note in v.notes]
    if s.value_test is not None:
        worst = max((hjb[k]["discretization_error"], k) for k in hjb)
        dominates = [k for k, n in hjb.items() if n["projection_error"] > n["discretization_error"]]
        out.append(f"Value test: the solver's error against the reduced ARE is at most {fmt(worst[0])} "
                   f"({worst[1][0]} l={worst[1][1]}); the projection error is the larger part in "
                   f"{len(dominates)} of {len(hjb)} entries.")
    return out


def study_markdown(result) -> str:
    """Tables and findings of a study (no figures, no settings)."""
    parts = []
    if result.failures:
        parts += [f"**{len(result.failures)} case(s) failed**; their entries are `nan` below:", ""]
        parts += [f"- {name}: {error}" for name, error in result.failures] + [""]
    parts += ["## Closed-loop costs of the full model", "", costs_markdown(result), ""]
    refs = references_markdown(result)
    if refs:
        parts += [refs, ""]
    gaps = gaps_markdown(result)
    if gaps:
        parts += ["## Gap of each feedback to the open-loop optimum", "", gaps, ""]
    vals = values_markdown(result)
    if vals:
        parts += ["## Value function against x'Px of the linearization", "", vals, ""]
    parts += ["## Findings", ""] + [f"- {line}" for line in findings(result)] + [""]
    return "\n".join(parts)


def settings_lines(result) -> list[str]:
    """The settings of a study as a fenced block."""
    d = dict(as_dict(result.settings), problem=as_dict(result.problem))
    return ["```", *(f"{k} = {json.dumps(v)}" for k, v in d.items()), "```"]


def write_study_report(result, out: str | pathlib.Path, *, figures: Sequence = (),
                       command: str = "") -> pathlib.Path:
    """Write ``out/report.md``: tables, findings, figures and settings of a study."""
    out = pathlib.Path(out)
    p = result.problem.build()
    lo, hi = p.control_bounds
    lines = [f"# Study of `{result.name}`: reduced HJB feedbacks on the full model", "",
             (f"Generated by `{command}` " if command else "Generated ")
             + f"on {time.strftime('%Y-%m-%d %H:%M')} ({platform.python_version()}, {platform.machine()}).", "",
             f"Problem: n = {p.n} states, m = {p.m} controls in [{', '.join(map(str, lo))}] x "
             f"[{', '.join(map(str, hi))}] (lower x upper bounds), discount {p.discount:g}; closed loops on "
             f"[0, {result.settings.T:g}] with {result.settings.integrator}, zero-order hold "
             f"{result.settings.hold:g}, cost on the output grid {result.settings.dt:g}.", "",
             study_markdown(result)]
    if figures:
        lines += ["## Figures", ""]
        for f in figures:
            f = pathlib.Path(f)
            lines += [f"![{f.stem}]({f.relative_to(out) if f.is_relative_to(out) else f})", ""]
    lines += ["## Settings", "", *settings_lines(result), ""]
    path = out / "report.md"
    from problems import replace_text

    replace_text(path, "\n".join(lines))
    return path
