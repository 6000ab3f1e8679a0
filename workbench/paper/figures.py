"""The paper's six figures and our error-split figure (PNG, matplotlib without pyplot).

Every figure is drawn from the cached results of the two studies
(:func:`workbench.paper.run_experiments`), except the first, which simulates the linear
example directly (a few seconds).

1. ``fig1_linear_states.png``: initial state, uncontrolled and LQR-controlled state of the
   linear example (space-time).
2. ``fig2_basis_vectors.png``: the dominant basis vector of each method (linear example).
3. ``fig3_value_ei.png``: ``v_hat(0.2 e_i)`` for l = 3 against ``x'Px`` (and the reduced ARE).
4. ``fig4_controls.png``: LQR and HJB closed-loop controls from ``x = 0.2 (B + C')``.
5. ``fig5_burgers_states.png``: Burgers uncontrolled and LQR-controlled states (space-time).
6. ``fig6_burgers_output_control.png``: Burgers output and control, LQR and HJB-Ricc (l = 4).
7. ``fig7_error_split.png`` (ours): projection error and HJB discretization error against l.
"""

from __future__ import annotations

import pathlib

import numpy as np

import problems

from ..feedback import linear_feedback
from ..figures import COLORS as _COLORS
from ..figures import new_figure, save
from ..pipeline import full_lqr
from .settings import FIGURE_RANK

__all__ = ["make_figures", "FIGURES"]

#: File names, in the order of the paper's figures (the last one is ours).
FIGURES = (
    "fig1_linear_states.png",
    "fig2_basis_vectors.png",
    "fig3_value_ei.png",
    "fig4_controls.png",
    "fig5_burgers_states.png",
    "fig6_burgers_output_control.png",
    "fig7_error_split.png",
)


def _space_time(ax, x, t, y, title):
    im = ax.pcolormesh(x, t, y, shading="auto", cmap="RdBu_r")
    ax.set_xlabel("x")
    ax.set_ylabel("t")
    ax.set_title(title)
    return im


def _save(fig, path: pathlib.Path) -> pathlib.Path:
    return save(fig, path)


def _subplots(*args, **kwargs):
    fig, axes = new_figure(*args, **kwargs)
    return fig, (axes[0, 0] if axes.size == 1 else axes.ravel())


def _rank(t1) -> int:
    ranks = t1.settings.reduction.ranks
    return FIGURE_RANK if FIGURE_RANK in ranks else ranks[-1]


def _fig1(t1, out: pathlib.Path) -> pathlib.Path:
    p = t1.problem.build()
    x = p.mesh.x
    x0 = p.initial_states["figure"]
    lq = full_lqr(t1.problem)
    T, dt = 1.5, 1e-2
    free = problems.simulate(p, x0, T, method="radau", dt=dt)
    ctrl = problems.simulate(p, x0, T, feedback=linear_feedback(lq.K), method="radau", dt=dt)
    fig, axes = _subplots(1, 3, figsize=(13, 3.6))
    axes[0].plot(x, x0)
    axes[0].set_xlabel("x")
    axes[0].set_title("initial state 0.2 * 1_(-0.8,-0.6)")
    vmax = float(np.abs(free.y).max())
    for ax, tr, title in ((axes[1], free, "uncontrolled"), (axes[2], ctrl, "LQR-controlled")):
        im = _space_time(ax, x, tr.t, tr.y, f"{title} state w(x, t)")
        im.set_clim(-vmax, vmax)
    fig.colorbar(im, ax=axes[1:].tolist(), shrink=0.8)
    fig.suptitle(f"linear example: LQR cost {ctrl.cost:.4g} (x'Px = {lq.value(x0):.4g}), "
                 f"uncontrolled {free.cost:.4g}", fontsize=9)
    return save(fig, out, tight=False)


def _fig2(t1, out):
    s = t1.settings.reduction
    p = t1.problem.build()
    fig, ax = _subplots(figsize=(6.5, 4))
    for m in s.methods:
        v = np.asarray(t1.entry(m, s.ranks[0]).arrays["first_vector"], dtype=float)
        v = v / np.abs(v).max() * np.sign(v[np.argmax(np.abs(v))])
        ax.plot(p.mesh.x, v, label=m, color=_COLORS.get(m))
    ax.set_xlabel("x")
    ax.set_title("dominant basis vector (first column of V, scaled to max 1)")
    ax.legend()
    return _save(fig, out)


def _fig3(t1, out):
    s = t1.settings.reduction
    p = t1.problem.build()
    rank = _rank(t1)
    fig, ax = _subplots(figsize=(7, 4.2))
    exact = t1.entry(s.methods[0], rank).arrays["ei_exact"]
    ax.plot(p.mesh.x, exact, "k-", lw=2.5, label="x'Px (exact)")
    for m in s.methods:
        a = t1.entry(m, rank).arrays
        ax.plot(p.mesh.x, a["ei_hjb"], "-", color=_COLORS.get(m), label=f"{m}: HJB v_l(W'x)")
        ax.plot(p.mesh.x, a["ei_reduced"], ":", color=_COLORS.get(m), label=f"{m}: reduced ARE")
    ax.set_xlabel("x_i")
    ax.set_title(f"value at x = {t1.settings.value_test.a} e_i, l = {rank}")
    ax.legend(fontsize=7, ncol=2)
    return _save(fig, out)


def _fig4(t1, out):
    s = t1.settings.reduction
    rank = _rank(t1)
    x = t1.settings.figure_states[0]
    fig, ax = _subplots(figsize=(7, 4.2))
    lq = t1.baseline("LQR", x).arrays
    ax.plot(lq["t"], lq["u_continuous"][:, 0], "k-", lw=2.5, label="LQR (full order, unbounded)")
    for m in s.methods:
        a = t1.entry(m, rank).arrays
        if f"u_{x}" in a:
            ax.step(a["t"], a[f"u_{x}"][:, 0], where="post", color=_COLORS.get(m), label=f"HJB {m}, l = {rank}")
    ax.set_xlabel("t")
    ax.set_ylabel("u(t)")
    ax.set_title(f"closed-loop controls from x = {t1.settings.value_test.a} (B + C')")
    ax.legend(fontsize=8)
    return _save(fig, out)


def _fig5(t2, out):
    s = t2.settings
    x = s.figure_states[0]
    p = t2.problem.build()
    fig, axes = _subplots(1, 2, figsize=(11, 3.8))
    ims = []
    for ax, kind, title in ((axes[0], "uncontrolled", "uncontrolled"), (axes[1], "LQR", "LQR-controlled")):
        a = t2.baseline(kind, x).arrays
        ims.append(_space_time(ax, p.mesh.x, a["t_y"], a["y"], f"Burgers {title}, w0 = 0.2 (1 - x^2)"))
    vmax = max(float(np.abs(t2.baseline(k, x).arrays["y"]).max()) for k in ("uncontrolled", "LQR"))
    for im in ims:
        im.set_clim(-vmax, vmax)
    fig.colorbar(ims[-1], ax=axes.tolist(), shrink=0.8)
    return save(fig, out, tight=False)


def _fig6(t2, out):
    s = t2.settings
    x = s.figure_states[0]
    fig, axes = _subplots(1, 2, figsize=(11, 3.8))
    lq = t2.baseline("LQR", x)
    axes[0].plot(lq.arrays["t"], lq.arrays["z"][:, 0], "k-", label=f"LQR (cost {lq.numbers['cost']:.4g})")
    axes[1].step(lq.arrays["t"], lq.arrays["u"][:, 0], "k-", where="post", label="LQR")
    for m, r in s.figure_cases:
        try:
            res = t2.entry(m, r)
        except KeyError:
            continue
        a = res.arrays
        if f"u_{x}" not in a:
            continue
        c = res.numbers["cost"][x]
        axes[0].plot(a["t"], a[f"z_{x}"][:, 0], color=_COLORS.get(m), label=f"HJB {m} l = {r} (cost {c:.4g})")
        axes[1].step(a["t"], a[f"u_{x}"][:, 0], where="post", color=_COLORS.get(m), label=f"HJB {m} l = {r}")
    axes[0].set_title("Burgers output z(t) = int w dx, w0 = 0.2 (1 - x^2)")
    axes[1].set_title("control u(t)")
    for ax in axes:
        ax.set_xlabel("t")
        ax.set_xlim(0, min(2.5, s.T))
        ax.legend(fontsize=8)
    return _save(fig, out)


def _fig7(t1, out):
    s = t1.settings.reduction
    fig, ax = _subplots(figsize=(7, 4.2))
    ranks = list(s.ranks)
    for m in s.methods:
        c = _COLORS.get(m)
        ax.semilogy(ranks, t1.column(m, "projection_error"), "o-", color=c, label=f"{m}: projection (reduced ARE vs x'Px)")
        ax.semilogy(ranks, t1.column(m, "discretization_error"), "s--", color=c, label=f"{m}: HJB vs reduced ARE")
    ax.set_xlabel("l")
    ax.set_xticks(ranks)
    ax.set_ylabel("mean relative error")
    ax.set_title("Table 1 error split: basis (projection, solid) vs HJB solver (dashed)")
    ax.legend(fontsize=6.5, ncol=2, loc="lower left")
    return _save(fig, out)


def make_figures(t1=None, t2=None, *, out: str | pathlib.Path) -> list[pathlib.Path]:
    """Write the figures that the given results support.

    Parameters
    ----------
    t1 : workbench.StudyResult, optional
        The Table 1 study: figures 1-4 and 7.
    t2 : workbench.StudyResult, optional
        The Table 2 study: figures 5 and 6.
    out : path
        Directory (created).

    Returns
    -------
    list of pathlib.Path
        The PNG files written.
    """
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    if t1 is not None:
        for name, fn in zip((FIGURES[0], FIGURES[1], FIGURES[2], FIGURES[3], FIGURES[6]),
                            (_fig1, _fig2, _fig3, _fig4, _fig7)):
            written.append(fn(t1, out / name))
    if t2 is not None:
        written.append(_fig5(t2, out / FIGURES[4]))
        written.append(_fig6(t2, out / FIGURES[5]))
    return sorted(written)
