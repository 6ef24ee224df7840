"""The report's figures: one public function per figure. Each takes the data computed once
(:class:`workflow.report.summary.ReportData`, or the groups / DataTree of a store, gathered on the way),
draws onto the axes the caller gives (else onto a new :class:`~matplotlib.figure.Figure`) and
returns the Figure; nothing is saved here (:mod:`workflow.report` saves). Matplotlib is used through
``Figure`` only: Agg canvas, no pyplot, no global state. Labels and display units come from the
problem description's :class:`~sts_core.description.Components`.

    >>> from matplotlib.figure import Figure
    >>> from workflow import open_results
    >>> fig = Figure(); ax = fig.subplots()
    >>> time_series_figure(open_results("s.zarr"), "x", description.states, ax=ax, select="theta1")

Colours as the paper: green bounds, red nominal, blue validation trajectories; dashed dark green the
bounds after falsification (group ``falsified``) when present; dashed purple a model's own reference
(``reference_motion(t, m)``) when it gives one.
"""

from __future__ import annotations

import json
import math
from typing import Any, Mapping, Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from sts_core.description import SYMBOLS, Components

from .summary import drawn_subset, report_data

__all__ = ["time_series_figure", "com_boxes_figure", "falsification_figure", "dzeta_effect_figure",
           "convergence_figure", "comparison_bounds_figure", "tradeoff_figure", "sensitivity_figure",
           "active_subspace_figure", "requirements_figure", "panels", "BOX_TIMES"]

GREEN = "#2ca02c"          # bounds (paper: green)
GREEN_FILL = "#98df8a"
DARK_GREEN = "#0b5d1e"     # falsified bounds (dashed)
RED = "#d62728"            # nominal
REFERENCE = "#9467bd"      # a model's own reference (reference_motion(t, m)), dashed
BLUE = "#1f77b4"           # validation trajectories
BOX_COLOURS = ("#00bcd4", "#e600e6", GREEN)  # t = 0 (cyan), 1.75 (magenta), 3.5 (green)
BOX_TIMES = (0.0, 1.75, 3.5)
TITLE_Y = 1.0  # every title placed, not laid out: Matplotlib's automatic placement measured every axis's tick
               # labels, a fifth of a report's drawing, to move titles that nothing here overlaps


def panels(components: Components) -> tuple[tuple[str, str, float], ...]:
    """(title, y label, scale from stored units) of each component's panel, from the description."""
    out = []
    for k, long_name in enumerate(components.long_names):
        scale, unit = components.display(k)
        label = components.label(k)
        named = long_name not in (label, components.names[k])  # a long name that only repeats the name says nothing
        out.append((f"{label}: {long_name}" if named else label,
                    f"{label} [{unit}]".replace(" m]", r"$\cdot$m]") if unit == "N m" else f"{label} [{unit}]", scale))
    return tuple(out)


def _figure(width: float, height: float, *, top: float = 0.65, bottom: float = 0.55, left: float = 0.85,
            right: float = 0.2, hspace: float = 0.3, wspace: float = 0.2) -> Figure:
    """A figure with fixed margins in inches (much faster than the constrained layout engine)."""
    fig = Figure(figsize=(width, height))
    fig.subplots_adjust(left=left / width, right=1 - right / width, top=1 - top / height, bottom=bottom / height,
                        hspace=hspace, wspace=wspace)
    return fig


def _given_axes(ax: Axes | Sequence[Axes] | None, n: int, what: str) -> list[Axes] | None:
    if ax is None:
        return None
    axes = [ax] if isinstance(ax, Axes) else list(ax)
    if len(axes) != n:
        raise ValueError(f"ax: {what} needs {n} axes, got {len(axes)}")
    return axes


def _index(components: Components, c: int | str) -> int:
    return components.names.index(c) if isinstance(c, str) else int(c)


def _line_alpha(n: int) -> float:
    """Thin blue lines: alpha 0.2 for a dense set (the paper's look), more opaque for a few."""
    return float(min(0.6, max(0.2, 12.0 / max(n, 1))))


def _tex(name: str) -> str:
    """m1 → $m_{1}$, lc2 → $l_{c2}$ (so that I1 and l1 stay distinguishable)."""
    return f"${name[0]}_{{{name[1:]}}}$" if len(name) > 1 else f"${name}$"


# ----------------------------------------------------------------------------------------------
# Time series: one panel per component


def time_series_figure(data: Any, sym: str, components: Components, *, ax: Axes | Sequence[Axes] | None = None,
                       fig: Figure | None = None, select: int | str | Sequence[int | str] | None = None,
                       max_drawn: int = 200, title: str | None = None, legend: bool = True) -> Figure:
    """Over-approximation [r̲(t), r̄(t)] of ``sym`` ("x", "y" or "u") for each component (or those in
    ``select``, names or indices): bounds, the validation trajectories (at most ``max_drawn``, every one
    leaving the bounds first; points outside marked ×), the nominal. ``ax``: one axis per drawn
    component (a single axis for one); else panels are laid out on ``fig`` or on a new figure."""
    d = report_data(data)
    if sym not in dict(SYMBOLS):
        raise ValueError(f"sym: one of x, y, u, got {sym!r}")
    info = panels(components)
    if select is None:
        sel = list(range(len(components)))
    else:
        sel = [_index(components, c) for c in ([select] if isinstance(select, (int, str)) else select)]
    axes = _given_axes(ax, len(sel), f"{len(sel)} component(s)")
    n = len(sel)
    V = d.values[sym]
    lo, up = d.lower[sym], d.upper[sym]
    flo, fup = d.f_lower[sym], d.f_upper[sym]
    nom = d.nominal[sym]
    ref = d.reference.get(sym)
    have_ref = ref is not None and bool(np.isfinite(ref[:, sel]).any())
    have_val = V is not None and V.shape[0] > 0
    any_outside = bool(have_val and lo is not None and up is not None and np.any((V < lo) | (V > up)))
    idx = drawn_subset(V, lo, up, max_drawn) if have_val else np.array([], dtype=int)
    ncols = min(2, n)
    nrows = (n + ncols - 1) // ncols
    handles = _legend_handles(len(idx), V.shape[0] if have_val else 0, have_val, flo is not None, any_outside,
                              have_ref)
    legend_rows = 1 if len(handles) <= 4 else 2
    if axes is None:
        if fig is None:
            bottom = 0.7 + 0.25 * legend_rows
            fig = _figure(11, 3.0 * nrows + 0.85 + bottom, top=0.85, bottom=bottom, hspace=0.32, wspace=0.2)
        grid = fig.subplots(nrows, ncols, sharex=True, squeeze=False).ravel()
        for a in grid[n:]:
            a.set_visible(False)
        axes = list(grid[:n])
        for a in axes[-ncols:]:
            a.set_xlabel("time t [s]")
        if n < len(grid):
            axes[-1].xaxis.set_tick_params(labelbottom=True)
        own = True
    else:
        fig = axes[0].figure
        for a in axes:
            a.set_xlabel("time t [s]")
        own = False
    t = d.t
    for a, k in zip(axes, sel):
        ptitle, ylabel, scale = info[k]
        if lo is not None and up is not None:
            a.fill_between(t, scale * lo[:, k], scale * up[:, k], color=GREEN_FILL, alpha=0.35, lw=0, zorder=1)
            a.plot(t, scale * lo[:, k], color=GREEN, lw=1.0, zorder=4)
            a.plot(t, scale * up[:, k], color=GREEN, lw=1.0, zorder=4)
        if flo is not None and fup is not None:
            a.plot(t, scale * flo[:, k], color=DARK_GREEN, lw=1.1, ls="--", zorder=5)
            a.plot(t, scale * fup[:, k], color=DARK_GREEN, lw=1.1, ls="--", zorder=5)
        if have_val:
            segs = np.empty((len(idx), len(t), 2))
            segs[:, :, 0] = t
            segs[:, :, 1] = scale * V[idx, :, k]
            a.add_collection(LineCollection(segs, colors=BLUE, linewidths=0.6, alpha=_line_alpha(len(idx)), zorder=2))
            if lo is not None and up is not None:
                out = (V[:, :, k] < lo[None, :, k]) | (V[:, :, k] > up[None, :, k])
                if out.any():
                    s, ti = np.nonzero(out)
                    keep = slice(None, None, max(1, len(s) // 2000))
                    a.plot(t[ti[keep]], scale * V[s[keep], ti[keep], k], "x", color="k", ms=3, zorder=6)
        if nom is not None:
            a.plot(t, scale * nom[:, k], color=RED, lw=1.4, zorder=7)
        if ref is not None and np.isfinite(ref[:, k]).any():
            a.plot(t, scale * ref[:, k], color=REFERENCE, lw=1.3, ls=(0, (4, 2)), zorder=8, label="reference")
        a.set_title(ptitle, fontsize=10, y=TITLE_Y)
        a.set_ylabel(ylabel)
        a.grid(True, alpha=0.3)
        a.set_xlim(t[0], t[-1])
        a.autoscale_view(scalex=False)
    if own:
        if title is not None:
            fig.suptitle(title, fontsize=12)
        if legend:
            cols = len(handles) if len(handles) <= 4 else math.ceil(len(handles) / 2)
            fig.legend(handles=handles, loc="lower center", ncols=cols, fontsize=9, frameon=False,
                       bbox_to_anchor=(0.5, 0.0))
    else:
        if title is not None and n == 1:
            axes[0].set_title(title, fontsize=10, y=TITLE_Y)
        if legend:
            axes[0].legend(handles=handles, fontsize=8, loc="best")
    return fig


def _legend_handles(n_drawn: int, n_valid: int, have_val: bool, have_fal: bool, outside: bool = False,
                    reference: bool = False) -> list:
    h = [Patch(facecolor=GREEN_FILL, edgecolor=GREEN, alpha=0.8, label="over-approximation (Proposition 1)")]
    if have_fal:
        h.append(Line2D([], [], color=DARK_GREEN, ls="--", lw=1.2, label="after falsification"))
    if have_val:
        extra = f" ({n_drawn} of {n_valid} drawn)" if n_drawn < n_valid else f" ({n_valid})"
        h.append(Line2D([], [], color=BLUE, lw=1.0, alpha=0.6, label="validation trajectories $P_s$" + extra))
    if outside:  # of the validation trajectories, outside the sampled bounds (the dashed ones contain them)
        h.append(Line2D([], [], color="k", marker="x", ls="none",
                        label="points outside the sampled bounds, before falsification" if have_fal
                        else "points outside the bounds"))
    h.append(Line2D([], [], color=RED, lw=1.6, label=r"nominal ($\hat p$)"))
    if reference:
        h.append(Line2D([], [], color=REFERENCE, lw=1.3, ls=(0, (4, 2)), label="the model's reference"))
    return h


# ----------------------------------------------------------------------------------------------
# Boxes of two outputs at a few times (the paper's CoM figures)


def com_boxes_figure(data: Any, components: Components, pair: tuple[int | str, int | str] = ("xCoM", "yCoM"), *,
                     times: Sequence[float] = BOX_TIMES, ax: Axes | None = None, fig: Figure | None = None,
                     equal: bool | None = None, title: str | None = None) -> Figure:
    """The boxes [r̲ʸ(t), r̄ʸ(t)] projected on two outputs (``pair``, names or indices of
    ``components``, the outputs) at ``times`` (cyan, magenta, green), the validation clouds at those
    times (blue), the nominal trajectory (red), the falsified boxes dashed. ``equal``: equal axis
    scales (default: when both outputs share a unit)."""
    d = report_data(data)
    i, j = (_index(components, c) for c in pair)
    (si, ui), (sj, uj) = components.display(i), components.display(j)
    if equal is None:
        equal = ui == uj
    if ax is None:
        fig = fig or _figure(8, 7, top=0.4, bottom=0.6, left=0.95)
        ax = fig.subplots()
    fig = ax.figure
    t = d.t
    handles = []
    nom = d.nominal["y"]
    if nom is not None:
        ax.plot(si * nom[:, i], sj * nom[:, j], color=RED, lw=1.5, zorder=5)
        handles.append(Line2D([], [], color=RED, lw=1.5,
                              label=rf"nominal trajectory ($\hat p$), $t\in[{t[0]:g}, {t[-1]:g}]$ s"))
    V = d.values["y"]
    lo, up = d.lower["y"], d.upper["y"]
    flo, fup = d.f_lower["y"], d.f_upper["y"]
    drew_cloud = False
    boxes = []
    for tb, colour in zip(times, BOX_COLOURS * (len(times) // len(BOX_COLOURS) + 1)):
        if tb < t[0] - 1e-9 or tb > t[-1] + 1e-9:
            continue
        k = int(np.argmin(np.abs(t - tb)))
        if V is not None and V.shape[0]:
            ax.scatter(si * V[:, k, i], sj * V[:, k, j], s=6, color=BLUE, alpha=0.7, lw=0, zorder=3)
            drew_cloud = True
        if lo is not None and up is not None:
            x0, y0 = si * lo[k, i], sj * lo[k, j]
            w, h = si * (up[k, i] - lo[k, i]), sj * (up[k, j] - lo[k, j])
            ax.add_patch(Rectangle((x0, y0), w, h, fill=False, edgecolor=colour, lw=1.8, zorder=4))
            boxes.append((x0 + w / 2, y0 + h / 2, w, h, colour))
            size = f"{w:.2g} {ui} × {h:.2g} {uj}" if ui != uj else f"{w:.2g} × {h:.2g} {ui}"
            handles.append(Line2D([], [], color=colour, lw=1.8,
                                  label=f"$[\\underline{{r^y}}, \\overline{{r^y}}]$ at t = {t[k]:g} s ({size})"))
        if flo is not None and fup is not None:
            ax.add_patch(Rectangle((si * flo[k, i], sj * flo[k, j]), si * (fup[k, i] - flo[k, i]),
                                   sj * (fup[k, j] - flo[k, j]), fill=False, edgecolor=DARK_GREEN, ls="--", lw=1.0,
                                   zorder=4))
    if flo is not None:
        handles.append(Line2D([], [], color=DARK_GREEN, ls="--", lw=1.0, label="after falsification"))
    if drew_cloud:
        handles.insert(1, Line2D([], [], color=BLUE, marker=".", ls="none",
                                 label=f"validation successors $P_s$ ({V.shape[0]}) at those times"))
    # a box collapsed to (nearly) a point stays visible as an open marker
    spans = [si * np.ptp(nom[:, i]) if nom is not None else 0.0, sj * np.ptp(nom[:, j]) if nom is not None else 0.0]
    for cx, cy, w, h, colour in boxes:
        if w <= 0.01 * max(spans[0], 1e-12) and h <= 0.01 * max(spans[1], 1e-12):
            ax.plot([cx], [cy], marker="s", ms=8, mfc="none", mec=colour, mew=1.8, zorder=4)
    ax.set_xlabel(f"{components.label(i)} [{ui}]")
    ax.set_ylabel(f"{components.label(j)} [{uj}]")
    ax.grid(True, alpha=0.3)
    if equal:
        ax.set_aspect("equal", adjustable="datalim")
    ax.margins(0.08)
    when = ", ".join(f"{tb:g}" for tb in times)
    ax.set_title(title or f"{components.label(i)}, {components.label(j)}: over-approximation boxes at t = {when} s",
                 fontsize=11, y=TITLE_Y)
    ax.legend(handles=handles, loc="best", fontsize=8.5, framealpha=0.9)
    return fig


# ----------------------------------------------------------------------------------------------
# Falsification


def falsification_figure(rounds: list[dict[str, Any]], *, ax: Sequence[Axes] | None = None, fig: Figure | None = None,
                         paper: bool = False) -> Figure:
    """Time spent per time step and the cost J_F(t) per round (``rounds`` from
    :func:`workflow.report.summary.falsification_rounds`); ``ax``: two axes (time, cost). ``paper``: name the
    paper's figure and its remark in the titles."""
    axes = _given_axes(ax, 2, "the falsification figure")
    own = axes is None
    if own:
        fig = fig or _figure(10, 7.2, top=0.95, bottom=0.6, hspace=0.32)
        axes = list(fig.subplots(2, 1, sharex=True))
    ax1, ax2 = axes
    fig = ax1.figure
    for k, r in enumerate(rounds):
        label = f"round {r['index'] if r['index'] is not None else k}"
        per = r["time_per_step"]
        if per is not None:
            if per.ndim == 0:
                ax1.step(r["t"], np.full(len(r["t"]), float(per)), where="mid", lw=1.5, label=label + " (apportioned)")
            else:
                ax1.step(r["t"][: len(per)], per, where="mid", lw=1.5, marker=".", ms=3, label=label)
        ax2.plot(r["t"], r["J_F"], lw=1.2, marker=".", ms=3, label=label)
    ax2.axhline(0.0, color="k", lw=0.8)
    ax1.set_ylabel("time spent per time step [s]")
    title = "Length of a falsification iteration per time step"
    if paper:
        title += " (paper: first 17 steps only, then impractical)"
    if any(r["time_per_step"] is not None and r["time_per_step"].ndim == 0 for r in rounds):
        title += "\napportioned: one local search covers every t at once, so round time / number of time steps"
    ax1.set_title(title, fontsize=10, y=TITLE_Y)
    if rounds:
        tmin = min(float(r["t"][0]) for r in rounds)
        tmax = max(float(r["t"][-1]) for r in rounds)
        if tmax > tmin:
            ax1.set_xlim(tmin, tmax)
    ax2.set_ylabel(r"$J_F(t)$ [sensitivity units]")
    ax2.set_xlabel("time t [s]")
    ax2.set_title(r"Cost $J_F(t)$ (negative: a sensitivity outside the sampled bounds was found)", fontsize=10,
                  y=TITLE_Y)
    for a in (ax1, ax2):
        a.grid(True, alpha=0.3)
        if a.get_legend_handles_labels()[0] and (len(rounds) > 1 or a is ax1):
            a.legend(fontsize=8.5, loc="best")
    if own:
        fig.suptitle("Falsification of the sampled sensitivity bounds" + (" (fig:FalsificationMetrics)" if paper else ""),
                     fontsize=12)
    return fig


# ----------------------------------------------------------------------------------------------
# Zoom on one output where Proposition 1's compensation d switches (the paper's ẏCoM detail)


def dzeta_effect_figure(data: Any, components: Components, parameters: Components, output: int | str = "dyCoM", *,
                        window: tuple[float, float] = (0.55, 0.70), compensation: Mapping[str, np.ndarray] | None = None,
                        switches: list[dict[str, Any]] | None = None, max_drawn: int = 200,
                        ax: Axes | Sequence[Axes] | None = None, fig: Figure | None = None,
                        paper: bool = False) -> Figure:
    """The bounds of one output in a time ``window`` with a marker at every sampled time, the
    validation trajectories and the nominal; below (when ``compensation``, from
    :func:`workflow.report.summary.compensation`, is given) the compensation term Σ_j dⁱ_j(π̲ⁱ_j − π̄ⁱ_j) with
    the ``switches`` of dⁱ (:func:`workflow.report.summary.d_switches`) dotted and labelled by parameter.
    ``ax``: one axis (the bounds) or two (bounds, compensation)."""
    d = report_data(data)
    comp = _index(components, output)
    scale, unit = components.display(comp)
    label = components.label(comp)
    t0, t1 = window
    sel = (d.t >= t0 - 1e-9) & (d.t <= t1 + 1e-9)
    if sel.sum() < 2:
        sel = np.ones_like(d.t, dtype=bool)
        t0, t1 = d.t[0], d.t[-1]
    t = d.t[sel]
    given = None if ax is None else ([ax] if isinstance(ax, Axes) else list(ax))
    own = given is None
    if own:
        two = compensation is not None
        fig = fig or _figure(10, 7.5 if two else 5.5, top=0.75, bottom=0.6, left=0.95, hspace=0.2)
        given = list(fig.subplots(2, 1, sharex=True, height_ratios=(2.2, 1))) if two else [fig.subplots()]
    if len(given) not in (1, 2):
        raise ValueError(f"ax: the d-effect figure needs 1 or 2 axes, got {len(given)}")
    ax, axc = given[0], (given[1] if len(given) == 2 and compensation is not None else None)
    fig = ax.figure
    lo, up, nom = d.lower["y"], d.upper["y"], d.nominal["y"]
    V = d.values["y"]
    handles = []
    if V is not None and V.shape[0]:
        idx = drawn_subset(V[:, sel], lo[sel] if lo is not None else None, up[sel] if up is not None else None,
                           max_drawn)
        segs = np.empty((len(idx), len(t), 2))
        segs[:, :, 0] = t
        segs[:, :, 1] = scale * V[idx][:, sel, comp]
        ax.add_collection(LineCollection(segs, colors=BLUE, linewidths=0.6, alpha=_line_alpha(len(idx)), zorder=2))
        extra = f" ({len(idx)} of {V.shape[0]} drawn)" if len(idx) < V.shape[0] else f" ({V.shape[0]})"
        handles.append(Line2D([], [], color=BLUE, alpha=0.6, label="validation trajectories $P_s$" + extra))
    n = comp + 1
    if lo is not None and up is not None:
        ax.fill_between(t, scale * lo[sel, comp], scale * up[sel, comp], color=GREEN_FILL, alpha=0.35, lw=0, zorder=1)
        ax.plot(t, scale * lo[sel, comp], color=GREEN, lw=1.3, marker="o", ms=3.5, zorder=4)
        ax.plot(t, scale * up[sel, comp], color=GREEN, lw=1.3, marker="o", ms=3.5, zorder=4)
        handles.insert(0, Line2D([], [], color=GREEN, marker="o", ms=3.5,
                                 label=rf"$\underline{{r^y_{n}}}$, $\overline{{r^y_{n}}}$ (markers: sampled times $T_s$)"))
    flo, fup = d.f_lower["y"], d.f_upper["y"]
    if flo is not None and fup is not None:
        ax.plot(t, scale * flo[sel, comp], color=DARK_GREEN, ls="--", lw=1.1, zorder=5)
        ax.plot(t, scale * fup[sel, comp], color=DARK_GREEN, ls="--", lw=1.1, zorder=5)
        handles.append(Line2D([], [], color=DARK_GREEN, ls="--", label="after falsification"))
    if nom is not None:
        ax.plot(t, scale * nom[sel, comp], color=RED, lw=1.4, zorder=6)
        handles.append(Line2D([], [], color=RED, lw=1.4, label=r"nominal ($\hat p$)"))
    ax.set_ylabel(f"{label} [{unit}]")
    ax.grid(True, alpha=0.3)
    ax.set_xlim(t0, t1)
    ax.autoscale_view(scalex=False)
    y0, y1 = ax.get_ylim()
    ax.set_ylim(y0, y1 + 0.3 * (y1 - y0))  # headroom for the legend
    ax.legend(handles=handles, fontsize=8.5, loc="upper left", ncols=2, framealpha=0.9)
    ax.set_title(f"Zoom on the {label} bounds: non-smooth where the compensation $d^{n}_j(t)$ switches", fontsize=10,
                 y=TITLE_Y)
    if axc is not None:
        corr = compensation["correction"]
        axc.plot(t, scale * corr[sel], color=GREEN, marker="o", ms=3.5, lw=1.2)
        axc.set_ylabel(rf"$d^{n}(t)(\underline{{\pi}}^{n}-\overline{{\pi}}^{n})$ [{unit}]", fontsize=9)
        axc.grid(True, alpha=0.3)
        switches = switches or []
        label_switches = len(switches) <= 8  # beyond that the labels would pile up: lines only (all in the JSON)
        for sw in switches:
            for a in (ax, axc):
                a.axvline(sw["t"], color="0.4", ls=":", lw=0.9, zorder=0)
            if not label_switches:
                continue
            items = ([f"+{_tex(p)}" for p in sw["on"]] + [f"−{_tex(p)}" for p in sw["off"]]
                     + [f"±{_tex(p)}" for p in sw["other_bound"]])
            if len(items) > 3:
                items = items[:3] + [f"(+{len(items) - 3})"]
            right = sw["t"] > t0 + 0.85 * (t1 - t0)
            axc.annotate("\n".join(items), (sw["t"], 1.0), xycoords=("data", "axes fraction"),
                         xytext=(-2 if right else 2, -2), textcoords="offset points", va="top",
                         ha="right" if right else "left", fontsize=9, color="0.2", math_fontfamily="dejavuserif",
                         bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8))
        axc.set_title(rf"compensation term of Proposition 1 (bound widening); dotted: $d^{n}_j$ switching on (+), "
                      r"off (−), or to the other bound (±)" + ("" if label_switches else
                                                               f"\n{len(switches)} switches: listed in summary.json"),
                      fontsize=9, y=TITLE_Y)
        c0, c1 = axc.get_ylim()
        axc.set_ylim(c0, c1 + 0.45 * (c1 - c0))  # room for the switch labels
        axc.set_xlabel("time t [s]")
    else:
        ax.set_xlabel("time t [s]")
    if own:
        fig.suptitle(r"Effect of $d^i_j(t)$ on the over-approximation bounds"
                     + (" (fig:CorrectionFactorVyCoMDetail)" if paper else ""), fontsize=12)
    return fig


# ----------------------------------------------------------------------------------------------
# Convergence in the number of samples


def convergence_figure(summary: Mapping[str, Any], *, ax: Sequence[Axes] | None = None,
                       fig: Figure | None = None) -> Figure:
    """Width of the over-approximation and corner violation rate against N (``summary`` from
    :func:`workflow.report.summary.convergence_summary`); ``ax``: two axes."""
    axes = _given_axes(ax, 2, "the convergence figure")
    own = axes is None
    if own:
        fig = fig or Figure(figsize=(10, 4.2))
        axes = list(fig.subplots(1, 2))
    ax1, ax2 = axes
    fig = ax1.figure
    rows = summary["rows"]
    N = [r["N"] for r in rows]
    for sym, _ in SYMBOLS:
        ax1.plot(N, [r[f"width_{sym}"] for r in rows], marker="o", label=sym)
    ax1.set_xscale("log")
    ax1.set_xticks(N, [str(n) for n in N])
    ax1.minorticks_off()
    ax1.set_xlabel("samples N of P_b")
    ax1.set_ylabel("mean width / width at the largest N")
    ax1.set_title("Width of the over-approximation", fontsize=10, y=TITLE_Y)
    ax1.grid(True, alpha=0.3)
    ax1.legend(fontsize=8)
    if summary["n_corners"]:
        for sym in ("x", "y", "u", "any"):
            ax2.plot(N, [100 * r[f"corners_leaving_{sym}"] for r in rows], marker="o", label=sym)
        ax2.set_ylabel("box corners leaving [%]")
        ax2.legend(fontsize=8)
    else:
        ax2.text(0.5, 0.5, "no corners simulated", ha="center", va="center", transform=ax2.transAxes)
    ax2.set_xscale("log")
    ax2.set_xticks(N, [str(n) for n in N])
    ax2.minorticks_off()
    ax2.set_xlabel("samples N of P_b")
    ax2.set_title("Corners outside the sampled over-approximation", fontsize=10, y=TITLE_Y)
    ax2.grid(True, alpha=0.3)
    if own:
        fig.suptitle("Convergence in the number of samples (sampled bounds, before refinement)", fontsize=11)
        fig.subplots_adjust(left=0.08, right=0.98, bottom=0.14, top=0.84, wspace=0.25)
    return fig


# ----------------------------------------------------------------------------------------------
# Comparison of controller designs (sts-reach compare)

DESIGN_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b")


def comparison_bounds_figure(bounds: Any, sym: str, components: Components, controllers: Sequence[str], *,
                             select: Sequence[int | str] | None = None, ax: Axes | Sequence[Axes] | None = None,
                             fig: Figure | None = None, title: str | None = None) -> Figure:
    """The final over-approximations of ``sym`` for several designs overlaid, one panel per component
    (or those in ``select``): each design's band edges in its colour, its reference dashed.
    ``bounds``: the comparison store's ``bounds`` group (a Dataset with a ``controller`` dimension)."""
    idx = [_index(components, c) for c in (select if select is not None else range(len(components)))]
    axes = _given_axes(ax, len(idx), "comparison_bounds_figure")
    if axes is None:
        cols = min(len(idx), 2)
        rows = math.ceil(len(idx) / cols)
        fig = fig or _figure(6.0 * cols, 2.6 * rows + 0.9)
        axes = list(np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel())[:len(idx)]
    fig = axes[0].figure
    t = np.asarray(bounds["time"].values, dtype=float)
    dim = dict(SYMBOLS)[sym]
    info = panels(components)
    for a, k in zip(axes, idx):
        title_k, ylabel, scale = info[k]
        for j, name in enumerate(controllers):
            colour = DESIGN_COLOURS[j % len(DESIGN_COLOURS)]
            one = bounds.sel(controller=name).isel({dim: k})
            lo, up = one[f"{sym}_lower"].values * scale, one[f"{sym}_upper"].values * scale
            a.fill_between(t, lo, up, color=colour, alpha=0.12, lw=0)
            a.plot(t, lo, color=colour, lw=1.1, label=name)
            a.plot(t, up, color=colour, lw=1.1)
            a.plot(t, one[f"{sym}_hat"].values * scale, color=colour, lw=0.8, ls="--")
        a.set_title(title_k, fontsize=9, y=TITLE_Y)
        a.set_ylabel(ylabel, fontsize=8)
        a.set_xlabel("t [s]", fontsize=8)
        a.tick_params(labelsize=7)
    axes[0].legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def tradeoff_figure(ranking_ds: Any, *, ax: Axes | None = None, fig: Figure | None = None) -> Figure:
    """The first two metric groups' scores of every analysed design (normalised: 1 is the normaliser's
    robustness), the Pareto front marked and joined. ``ranking_ds``: the comparison store's ``ranking``."""
    if ax is None:
        fig = fig or _figure(6.4, 5.0, left=0.9, bottom=0.7)
        ax = fig.subplots()
    fig = ax.figure
    groups = [str(g) for g in ranking_ds["metric_group"].values]
    if len(groups) < 2:
        raise ValueError("tradeoff_figure: needs at least two metric groups (the metrics' 'group' keys)")
    gs = ranking_ds["group_score"].values
    names = [str(n) for n in ranking_ds["controller"].values]
    ok = ranking_ds["status"].values == 0
    front = (ranking_ds["pareto"].values == 1) & ok
    ax.scatter(gs[ok & ~front, 0], gs[ok & ~front, 1], color=BLUE, s=28, label="design", zorder=3)
    order = np.flatnonzero(front)[np.argsort(gs[front, 0])]
    ax.plot(gs[order, 0], gs[order, 1], color=RED, lw=1.2, marker="o", ms=6, label="Pareto front", zorder=4)
    for i in np.flatnonzero(ok):
        ax.annotate(names[i], (gs[i, 0], gs[i, 1]), fontsize=7, xytext=(4, 3), textcoords="offset points")
    ax.set_xlabel(f"{groups[0]} (normalised worst-case deviation; lower is more robust)", fontsize=8)
    ax.set_ylabel(f"{groups[1]} (normalised worst-case deviation)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return fig


# ----------------------------------------------------------------------------------------------
# Which parameter matters, and when (the store's sensitivity group)


def sensitivity_figure(sensitivity: Any, components: Mapping[str, Components], *,
                       symbols: Sequence[str] = ("x", "y", "u"), quantity: str = "total_upper",
                       ax: Sequence[Axes] | None = None, fig: Figure | None = None, title: str | None = None) -> Figure:
    """Heat maps (parameter × time) of ``quantity`` of the ``sensitivity`` group for every component of each
    of ``symbols``, a column each (default: the DGSM bound on the total Sobol index; "first_lower",
    "width_share"), on one colour scale from 0 to 1 (values above 1, which the DGSM bound may take, drawn
    as 1). ``components``: x, y, u and p → their :class:`Components` (a description's ``components``).
    ``ax``: one axis per component, in that order."""
    for sym in symbols:
        if sym not in dict(SYMBOLS):
            raise ValueError(f"symbols: each one of x, y, u, got {sym!r}")
    counts = [len(components[sym]) for sym in symbols]
    axes = _given_axes(ax, sum(counts), f"{sum(counts)} component(s)")
    if axes is None:
        rows, cols = max(counts), len(symbols)
        fig = fig or _figure(5.0 * cols + 1.2, 1.55 * rows + 1.4, top=0.85, bottom=0.55, left=0.6, right=1.2,
                             hspace=0.5, wspace=0.12)
        grid = fig.subplots(rows, cols, sharex=True, sharey=True, squeeze=False)
        axes = []
        for c, n in enumerate(counts):
            axes += list(grid[:n, c])
            for a in grid[n:, c]:
                a.set_visible(False)
            grid[n - 1, c].set_xlabel("time t [s]", fontsize=8)
            grid[n - 1, c].xaxis.set_tick_params(labelbottom=True)
    fig = axes[0].figure
    t = np.asarray(sensitivity["time"].values, dtype=float)
    parameters = components["p"]
    image, a_iter = None, iter(axes)
    for sym in symbols:
        dim = dict(SYMBOLS)[sym]
        data = sensitivity[f"{quantity}_{sym}"].transpose(dim, "param", "time").values
        for k in range(len(components[sym])):
            a = next(a_iter)
            image = a.imshow(np.clip(data[k], 0.0, 1.0), aspect="auto", origin="lower", cmap="viridis", vmin=0.0,
                             vmax=1.0, interpolation="nearest", extent=(t[0], t[-1], -0.5, len(parameters) - 0.5))
            a.set_yticks(range(len(parameters)), parameters.names, fontsize=6)  # plain names: no mathtext, I1 ≠ l1
            name, long_name = components[sym].names[k], components[sym].long_names[k]
            a.set_title(f"{sym}: {name}" + (f" ({long_name})" if long_name != name else ""), fontsize=8, y=TITLE_Y)
            a.tick_params(axis="x", labelsize=7)
    if image is not None:
        bar = fig.colorbar(image, ax=axes, fraction=0.02, pad=0.01, extend="max")
        bar.set_label({"total_upper": "bound on the total Sobol index", "first_lower": "bound on the first-order index",
                       "width_share": "share of the width bound"}.get(quantity, quantity), fontsize=8)
        bar.ax.tick_params(labelsize=7)
    if title is not None:
        fig.suptitle(title, fontsize=11)
    return fig


def active_subspace_figure(sensitivity: Any, parameters: Components, *, ax: Sequence[Axes] | None = None,
                           fig: Figure | None = None) -> Figure:
    """The active subspace of x, y and u over the whole motion: each eigenvalue of C over their sum (log
    scale), and the weights of the first eigenvector per parameter. ``ax``: two axes."""
    axes = _given_axes(ax, 2, "the active-subspace figure")
    own = axes is None
    if own:
        fig = fig or _figure(11, 4.2, top=0.7, bottom=0.75, left=0.8, wspace=0.25)
        axes = list(fig.subplots(1, 2))
    ax1, ax2 = axes
    fig = ax1.figure
    n_p = len(parameters)
    width = 0.8 / len(SYMBOLS)
    for k, (sym, _) in enumerate(SYMBOLS):
        values = np.asarray(sensitivity[f"eigenvalues_{sym}"].values, dtype=float)
        share = values / values.sum() if values.sum() > 0 else values
        with np.errstate(divide="ignore"):  # log10 on a linear axis: a log axis's tick labels cost 0.1 s of mathtext
            ax1.plot(np.arange(1, n_p + 1), np.where(share > 0, np.log10(share), np.nan), marker="o", label=sym)
        vector = sensitivity[f"eigenvectors_{sym}"].transpose("param", "mode").values[:, 0]
        ax2.bar(np.arange(n_p) + (k - 1) * width, vector, width, label=f"{sym} ({100 * share[0]:.0f} %)")
    ax1.set_xticks(range(1, n_p + 1))
    ax1.set_xlabel("eigenvalue index", fontsize=8)
    ax1.set_ylabel("log10(eigenvalue / sum of eigenvalues)", fontsize=8)
    ax1.set_title("Spectrum of C = E[S~' S~] over P_b and time", fontsize=10, y=TITLE_Y)
    ax1.grid(True, alpha=0.3)
    ax1.legend(fontsize=8)
    ax2.set_xticks(range(n_p), parameters.names, fontsize=8)
    ax2.axhline(0.0, color="k", lw=0.6)
    ax2.set_ylabel("weight in the first eigenvector", fontsize=8)
    ax2.set_title("First direction (its share of the spectrum)", fontsize=10, y=TITLE_Y)
    ax2.legend(fontsize=8)
    if own:
        fig.suptitle("Active subspace of the scaled sensitivities S~ = diag(1/sigma) S diag(b - a)", fontsize=11)
    return fig


# ----------------------------------------------------------------------------------------------
# Requirements: the signal, its limits, its bounds and its counterexample


def requirements_figure(requirements: Any, data: Any, components: Mapping[str, Components],
                        names: Sequence[str] | None = None, *, ax: Axes | Sequence[Axes] | None = None,
                        fig: Figure | None = None) -> Figure:
    """One panel per requirement (``names``, default: those violated or undecided) of the ``requirements``
    group: its signal in its own unit (the deviation from the reference when relative) over time, the final
    bounds (green), its limits over its window (red, dashed), the counterexample (black) or the simulated
    trajectory nearest to violating it (grey), the reference (red) and where the verdict is decided (×)."""
    req = requirements if not hasattr(requirements, "children") else requirements["requirements"].to_dataset()
    d = report_data(data)
    specs = {r["name"]: r for r in json.loads(req.attrs["requirements"])}
    all_names = [str(n) for n in req["requirement"].values]
    if names is None:
        names = [n for n in all_names if str(req["verdict"].sel(requirement=n).values) != "holds"]
    axes = _given_axes(ax, len(names), f"{len(names)} requirement(s)")
    if axes is None:
        ncols = min(2, max(len(names), 1))
        nrows = max(1, (len(names) + ncols - 1) // ncols)
        fig = fig or _figure(11 if ncols == 2 else 8.5, 3.4 * nrows + 1.9, top=0.75, bottom=1.25, hspace=0.45)
        grid = fig.subplots(nrows, ncols, squeeze=False).ravel()
        for a in grid[len(names):]:
            a.set_visible(False)
        axes = list(grid[:len(names)])
    fig = axes[0].figure if axes else fig
    t = d.t
    dims = dict(SYMBOLS)
    for a, name in zip(axes, names):
        one, spec = req.sel(requirement=name), specs[name]
        sym = spec["symbol"]
        k = list(components[sym].names).index(spec["signal"].split(".")[-1])
        scale = spec["scale"]
        ref = d.nominal[sym][:, k] if d.nominal[sym] is not None else np.zeros_like(t)
        shift = ref if spec["relative"] else 0.0
        lo = d.f_lower[sym] if d.f_lower[sym] is not None else d.lower[sym]
        up = d.f_upper[sym] if d.f_upper[sym] is not None else d.upper[sym]
        a.fill_between(t, scale * (lo[:, k] - shift), scale * (up[:, k] - shift), color=GREEN_FILL, alpha=0.45, lw=0)
        a.plot(t, scale * (lo[:, k] - shift), color=GREEN, lw=1.0)
        a.plot(t, scale * (up[:, k] - shift), color=GREEN, lw=1.0)
        if not spec["relative"]:
            a.plot(t, scale * ref, color=RED, lw=1.2)
        verdict = str(one["verdict"].values)
        which = "counterexample" if verdict == "violated" else "nearest"
        traj = one[f"{which}_{sym}"].transpose("t", dims[sym]).values[:, k]
        if np.all(np.isfinite(traj)):
            a.plot(t, scale * (traj - shift), color="k" if verdict == "violated" else "0.45",
                   ls="-" if verdict == "violated" else "--", lw=1.3)
        t1, t2 = spec["window"]
        pad = 0.02 * (t[-1] - t[0])
        for limit in ("lower", "upper"):
            if spec[limit] is not None:
                a.axhline(spec[limit] * scale, color=RED, ls=":", lw=0.8, zorder=5)  # outside its window: faint
                a.hlines(spec[limit] * scale, t1 - (pad if t2 == t1 else 0), t2 + (pad if t2 == t1 else 0), color=RED,
                         ls="--", lw=2.0, zorder=6)
        if spec["operator"] != "always" or (t1, t2) != (t[0], t[-1]):
            a.axvspan(t1 - (pad / 2 if t2 == t1 else 0), t2 + (pad / 2 if t2 == t1 else 0), color="0.8", alpha=0.5,
                      lw=0, zorder=0)
        tc = float(one["time"])
        if np.all(np.isfinite(traj)):
            kc = int(np.argmin(np.abs(t - tc)))
            a.plot(t[kc], scale * (traj[kc] - shift[kc] if spec["relative"] else traj[kc]), "x", color="k", ms=8,
                   mew=2, zorder=8)
        margin = float(one["margin_upper"] if verdict == "violated" else one["margin_lower"])
        a.set_title(f"{name}: {verdict.upper()} (margin {margin:+.3g} {spec['unit']})", fontsize=10, y=TITLE_Y)
        label = components[sym].label(k)
        a.set_ylabel(f"{label}{' − reference' if spec['relative'] else ''} [{spec['unit']}]")
        a.set_xlabel("time t [s]")
        a.grid(True, alpha=0.3)
        a.set_xlim(t[0], t[-1] + (pad if t2 >= t[-1] else 0))
    if axes and ax is None:
        handles = [Patch(facecolor=GREEN_FILL, edgecolor=GREEN, label="final bounds"),
                   Line2D([], [], color=RED, ls="--", lw=2.0, label="limit (its window shaded)"),
                   Line2D([], [], color="k", lw=1.3, label="counterexample (violated)"),
                   Line2D([], [], color="0.45", ls="--", lw=1.3, label="nearest simulated trajectory (undecided)"),
                   Line2D([], [], color=RED, lw=1.2, label="reference"),
                   Line2D([], [], color="k", marker="x", ls="none", mew=2, label="where it is decided")]
        fig.legend(handles=handles, loc="lower center", ncols=3 if len(axes) > 1 else 2, fontsize=9, frameon=False,
                   bbox_to_anchor=(0.5, 0.0))
        fig.suptitle("Requirements that are not shown to hold", fontsize=12)
    return fig
