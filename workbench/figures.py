"""Figures of a study (PNG): state norms, controls, and costs against the rank.

Drawn from the cached results with matplotlib's object-oriented API (``Figure`` without
``pyplot``), imported when a figure is drawn: importing this module neither imports
matplotlib nor changes the user's backend.

1. ``states.png``: ``|y(t)|`` (Euclidean) from each initial state: no control, LQR, the
   open-loop optimum, and each method's HJB feedback at the largest rank.
2. ``controls.png``: the first control component ``u(t)`` of the same runs.
3. ``costs.png``: closed-loop cost against the rank per method, with the reference rows.
"""

from __future__ import annotations

import pathlib
from typing import Any

import numpy as np

__all__ = ["study_figures", "new_figure", "save", "COLORS", "FIGURES"]

#: Colors of the basis methods in every figure.
COLORS = {"POD": "tab:blue", "PODadj": "tab:green", "BT": "tab:red", "Ricc": "tab:purple"}
_REFERENCE = {"uncontrolled": ("0.6", "--"), "LQR": ("k", "-"), "open_loop": ("tab:orange", ":"),
              "LQR_snapped": ("0.3", "-.")}
#: File names of :func:`study_figures`.
FIGURES = ("states.png", "controls.png", "costs.png")


def new_figure(*args: Any, **kwargs: Any):
    """``(figure, axes)`` like ``pyplot.subplots``, without pyplot (no backend involved)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=kwargs.pop("figsize", (7, 4.2)))
    axes = fig.subplots(*args, squeeze=False, **kwargs)
    return fig, axes


def save(fig, path: pathlib.Path, *, tight: bool = True) -> pathlib.Path:
    """Write ``fig`` as PNG (110 dpi)."""
    if tight:
        fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def _runs(result, x: str):
    """(label, t, arrays-key prefix arrays, style) of the runs from ``x`` to plot."""
    s = result.settings
    top = s.reduction.ranks[-1]
    runs = []
    for kind in ("uncontrolled", "LQR", "open_loop"):
        if result.has_baseline(kind):
            a = result.baseline(kind, x).arrays
            if "u" not in a:  # the case failed
                continue
            color, ls = _REFERENCE[kind]
            runs.append((kind, a["t"], a["ynorm"], a["u"], dict(color=color, ls=ls)))
    for m in s.reduction.methods:
        a = result.entry(m, top).arrays
        if f"u_{x}" in a:
            runs.append((f"HJB {m} l={top}", a["t"], a[f"ynorm_{x}"], a[f"u_{x}"], dict(color=COLORS.get(m))))
    return runs


def study_figures(result, *, out: str | pathlib.Path) -> list[pathlib.Path]:
    """Write the three figures of a study (module docstring) to ``out`` (created).

    Returns
    -------
    list of pathlib.Path
        The PNG files written, in the order of :data:`FIGURES`.
    """
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    s = result.settings
    states = s.initial_states
    k = max(len(states), 1)
    written = []
    fig, axes = new_figure(1, k, figsize=(5.5 * k, 3.8))
    for ax, x in zip(axes[0], states):
        for label, t, ynorm, _, style in _runs(result, x):
            ax.plot(t, np.asarray(ynorm, dtype=float), label=label, **style)
        ax.set_xlabel("t")
        ax.set_ylabel("|y(t)|")
        ax.set_title(f"{result.name}: state norm from {x}")
        ax.legend(fontsize=7)
    written.append(save(fig, out / FIGURES[0]))
    fig, axes = new_figure(1, k, figsize=(5.5 * k, 3.8))
    for ax, x in zip(axes[0], states):
        for label, t, _, u, style in _runs(result, x):
            u = np.asarray(u, dtype=float).reshape(len(t), -1)
            ax.step(t, u[:, 0], where="post", label=label, **style)
        ax.set_xlabel("t")
        ax.set_ylabel("u_1(t)")
        ax.set_title(f"control from {x} (held)")
        ax.legend(fontsize=7)
    written.append(save(fig, out / FIGURES[1]))
    fig, axes = new_figure(1, k, figsize=(5.5 * k, 3.8))
    ranks = list(s.reduction.ranks)
    for ax, x in zip(axes[0], states):
        for m in s.reduction.methods:
            ax.plot(ranks, result.costs(m, x), "o-", color=COLORS.get(m), label=f"HJB {m}")
        for kind in ("LQR", "uncontrolled", "open_loop", "LQR_snapped"):
            if result.has_baseline(kind):
                color, ls = _REFERENCE[kind]
                ax.axhline(result.baseline(kind, x).numbers["cost"], color=color, ls=ls, label=kind)
        ax.set_xlabel("rank l")
        ax.set_xticks(ranks)
        ax.set_ylabel("closed-loop cost")
        ax.set_title(f"cost against the rank from {x}")
        ax.legend(fontsize=7)
    written.append(save(fig, out / FIGURES[2]))
    return written
