"""The report of a search (``sts-reach tune``): the confirmed ranking as ``sts-reach compare`` reports it
(:func:`~workflow.design.compare_report.comparison_report`), then the search itself: the best design's
values against the baseline's (and its gain against the authors' TCST gain, for the STS system), every
stage's designs and cost, how well the screen
predicted the confirmed ranking, and the screened designs in the plane of the first two metric groups with
their Pareto front."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from sts_core import ranking

from ..report.files import png_bytes, write_file
from ..report.summary import to_jsonable
from .compare_report import comparison_report, comparison_summary, design_config

TCST = "authors TCST"  # the STS system's design to beat, when a search has it among its references


def _open(root: Path, group: str) -> xr.Dataset:
    return xr.open_zarr(root, group=group, consolidated=False, chunks=None).load()


def tune_summary(store: str | Path) -> dict[str, Any]:
    """Everything the search's report states, from its store."""
    root = Path(store)
    screen = _open(root, "screen")
    record = json.loads(screen.attrs["record"])
    names = [str(n) for n in screen["design"].values]
    stages = [str(s) for s in screen["stage"].values]
    confirmed = comparison_summary(root)
    refs = [r["name"] for r in json.loads(screen.attrs["references"])]
    searched = [r for r in confirmed["designs"] if r["design"] not in refs and r["status"] == "analysed"]
    best = searched[0] if searched else None
    by_name = {r["design"]: r for r in confirmed["designs"]}
    score = screen["score"].values
    # the screen's prediction of the confirmed ranking, on the designs confirmed (the references among them)
    both = [n for n in by_name if n in names and np.isfinite(score[names.index(n), 0])
            and np.isfinite(by_name[n]["score"])]
    rho, p, n = ranking.rank_correlation(np.array([score[names.index(d), 0] for d in both]),
                                         np.array([by_name[d]["score"] for d in both]))
    # the screen's ranking against each later stage's, on the designs evaluated at both (the references aside)
    by_stage = {}
    for j, stage in enumerate(stages[1:], start=1):
        pair = np.isfinite(score[:, 0]) & np.isfinite(score[:, j]) & ~np.isin(names, refs)
        r, pv, k = ranking.rank_correlation(score[pair, 0], score[pair, j])
        by_stage[stage] = {"rho": r, "p_value": pv, "n": k}
    out: dict[str, Any] = {
        "search": json.loads(screen.attrs["search"]), "finalists": json.loads(screen.attrs["finalists"]),
        "stages": [{"stage": s, "designs": len(record[s]["designs"]), "seconds": record[s]["seconds"],
                    "seconds_per_design": record[s]["seconds"] / max(len(record[s]["designs"]), 1),
                    "computed_chunks": sum(record[s]["computed_chunks"].values()), "failed": record[s]["failed"]}
                   for s in record],
        "confirm": json.loads(screen.attrs.get("confirm", "null")),
        "screen_spearman_on_confirmed": {"rho": rho, "p_value": p, "n": n, "designs": both},
        "screen_spearman_by_stage": by_stage,
        "references": refs, "best": None, "beats_tcst": None, "confirmed_ranking": confirmed}
    if best is not None:
        values = dict(zip((str(w) for w in screen["variable"].values),
                          screen["design_value"].values[names.index(best["design"])]))
        nominal = dict(zip((str(w) for w in screen["variable"].values), screen["design_value"].values[0]))
        tcst = by_name.get(TCST)
        out["best"] = {"design": best["design"], "score": best["score"], "confirmed": best["confirmed"],
                       "epsilon": best["epsilon"], "values": values, "nominal": nominal, "metrics": best["metrics"],
                       "screen_score": float(score[names.index(best["design"]), 0])}
        if tcst is not None and tcst["status"] == "analysed":
            out["beats_tcst"] = bool(best["score"] < tcst["score"] and best["confirmed"])
            out["gain_against_tcst"] = _gain_difference(root, best["key"], tcst["key"])
    return out


def _gain(root: Path, key: str) -> tuple[np.ndarray, np.ndarray]:
    ref = xr.open_zarr(root / "designs" / key, group="reference", consolidated=False)
    return ref["time"].values, ref["K_lqr"].transpose("time", "input", "state").values


def _gain_difference(root: Path, key: str, tcst_key: str) -> dict[str, float]:
    """‖K_best(t) − K_TCST(t)‖ / ‖K_TCST(t)‖ (Frobenius): its median and maximum over the grid before tf, and
    its value at tf (apart: there an LQR's gain is R⁻¹BᵀS of its terminal weight, eq. (eq:Ric)'s boundary)."""
    t, K = _gain(root, key)
    _, K_t = _gain(root, tcst_key)
    rel = np.linalg.norm(K - K_t, axis=(1, 2)) / np.linalg.norm(K_t, axis=(1, 2))
    return {"median": float(np.median(rel[:-1])), "max_before_tf": float(np.max(rel[:-1])), "at_tf": float(rel[-1])}


def gain_figure(root: Path, keys: dict[str, str], description) -> Figure:
    """Every entry of K(t) of the given designs (name → design key), one panel per input, the axes scaled to
    the horizon before tf (at tf an LQR's gain is its terminal weight's R⁻¹BᵀS, often far larger)."""
    from ..report.figures import DESIGN_COLOURS, _figure

    n_u = len(description.inputs)
    fig = _figure(12, 2.4 * n_u + 1.0, top=0.6, bottom=0.5, left=1.1, hspace=0.4)
    axes = np.atleast_1d(fig.subplots(n_u, 1, sharex=True))
    gains = {name: _gain(root, key) for name, key in keys.items()}
    for i, a in enumerate(axes):
        for j, (name, (t, K)) in enumerate(gains.items()):
            for k in range(K.shape[2]):
                a.plot(t, K[:, i, k], color=DESIGN_COLOURS[j % len(DESIGN_COLOURS)], lw=0.9,
                       label=name if (i == 0 and k == 0) else None)
        inner = np.concatenate([K[:-1, i].ravel() for _, K in gains.values()])
        lo, hi = float(inner.min()), float(inner.max())
        pad = 0.08 * (hi - lo or 1.0)
        a.set_ylim(lo - pad, hi + pad)
        a.set_ylabel(f"K[{description.inputs.names[i]}, ·]", fontsize=8)
        a.grid(alpha=0.3)
    axes[-1].set_xlabel("time t [s]", fontsize=8)
    axes[0].legend(fontsize=8)
    fig.suptitle("The feedback gains K(t), each input's row (every state's entry a line; scaled to t < tf)",
                 fontsize=10)
    return fig


def screen_figure(screen: xr.Dataset) -> Figure:
    """The screened designs in the plane of the first two metric groups' scores at the screen, the Pareto
    front joined, the references and the finalists marked."""
    from ..report.figures import BLUE, RED, _figure

    fig = _figure(6.8, 5.2, left=0.9, bottom=0.7)
    ax = fig.subplots()
    g = screen["group_score"].values
    names = [str(n) for n in screen["design"].values]
    groups = [str(x) for x in screen["metric_group"].values]
    ok = np.all(np.isfinite(g[:, :2]), axis=1)
    front = ranking.pareto_front(np.where(ok[:, None], g[:, :2], np.nan))
    ax.scatter(g[ok & ~front, 0], g[ok & ~front, 1], s=10, color=BLUE, alpha=0.5, label="screened designs")
    order = np.flatnonzero(front)[np.argsort(g[front, 0])]
    ax.plot(g[order, 0], g[order, 1], color=RED, marker="o", ms=4, lw=1.0, label="Pareto front")
    refs = [r["name"] for r in json.loads(screen.attrs["references"])]
    for i, n in enumerate(names):
        if ok[i] and (n in refs or screen["finalist"].values[i]):
            ax.annotate(n, (g[i, 0], g[i, 1]), fontsize=7, xytext=(4, 3), textcoords="offset points")
            ax.scatter([g[i, 0]], [g[i, 1]], s=30, facecolor="none", edgecolor="k")
    from matplotlib.ticker import FormatStrFormatter

    ax.set_xscale("log")  # ratios to the baseline design's: the good designs crowd near and below 1
    ax.set_yscale("log")
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_formatter(FormatStrFormatter("%g"))
        axis.set_minor_formatter(FormatStrFormatter("%g"))
        axis.set_tick_params(which="both", labelsize=7)
    ax.set_xlabel(f"{groups[0]} (normalised, log scale; lower: more robust)", fontsize=8)
    ax.set_ylabel(f"{groups[1]} (normalised, log scale)", fontsize=8)
    ax.set_title(f"The screen ({int(ok.sum())} designs)", fontsize=10, y=1.0)
    ax.grid(alpha=0.3)
    ax.margins(0.12)
    ax.legend(fontsize=7)
    return fig


def tune_markdown(s: dict[str, Any]) -> str:
    L = ["", "## The search", ""]
    b = s["best"]
    if b is None:
        L += ["No searched design could be confirmed.", ""]
    else:
        verdict = ("**beats the authors' TCST controller**" if s["beats_tcst"] else
                   "does **not** beat the authors' TCST controller" if s["beats_tcst"] is False else
                   f"is measured against the baseline design {s['references'][0]!r}")
        L += [f"The best searched design, `{b['design']}`, scores {b['score']:.4g} confirmed (screen: "
              f"{b['screen_score']:.4g}; bounds {'confirmed' if b['confirmed'] else 'NOT confirmed'}, ε = "
              f"{b['epsilon']:.4g}) and {verdict}." + (
                  f" Its gain differs from the TCST gain by {100 * s['gain_against_tcst']['median']:.0f} % (median over "
                  f"time of the relative Frobenius norm; at most {100 * s['gain_against_tcst']['max_before_tf']:.0f} % "
                  f"before tf, {100 * s['gain_against_tcst']['at_tf']:.0f} % at tf, where an LQR's gain is its "
                  "terminal weight's R⁻¹BᵀS)."
                  if "gain_against_tcst" in s else ""), "",
              f"| design variable | value | the baseline's ({s['references'][0]}) |", "|---|---|---|"]
        L += [f"| {w} | {v:.4g} | {b['nominal'][w]:.4g} |" for w, v in b["values"].items()]
        L.append("")
    sp = s["screen_spearman_on_confirmed"]
    L += ["| stage | designs | seconds | seconds per design | chunks computed | failed |", "|---|---|---|---|---|---|"]
    L += [f"| {r['stage']} | {r['designs']} | {r['seconds']:.1f} | {r['seconds_per_design']:.2f} | "
          f"{r['computed_chunks']} | {len(r['failed'])} |" for r in s["stages"]]
    c = s["confirm"] or {"designs": [], "timings": {"confirm": float("nan")}, "computed_chunks": "", "failed": []}
    L.append(f"| confirm (the whole analysis) | {len(c['designs'])} | {c['timings']['confirm']:.1f} | "
             f"{c['timings']['confirm'] / max(len(c['designs']), 1):.2f} | {c['computed_chunks']} | {len(c['failed'])} |")
    L += ["", f"The screen's score against the confirmed one, on the {sp['n']} designs confirmed: Spearman ρ = "
          + (f"{sp['rho']:.3f}" if sp["rho"] == sp["rho"] else "— (fewer than 3)") + "."]
    later = [f"{st}: ρ = {v['rho']:.3f} ({v['n']} designs)" for st, v in s["screen_spearman_by_stage"].items()
             if v["rho"] == v["rho"]]
    if later:
        L.append("The screen's ranking against each later stage's, on the searched designs evaluated at both: "
                 + "; ".join(later) + ".")
    L.append("")
    return "\n".join(L) + "\n"


def tune_report(store: str | Path, out_dir: Path) -> list[Path]:
    """The confirmed ranking's report, then the search's section and figures, into ``out_dir``."""
    root, out_dir = Path(store), Path(out_dir)
    paths = comparison_report(root, out_dir)
    s = tune_summary(root)
    screen = _open(root, "screen")
    fig_paths = []
    if screen.sizes["metric_group"] >= 2:
        fig_paths.append(out_dir / "screen.png")
        write_file(fig_paths[-1], png_bytes(screen_figure(screen), 110))
    by_name = {r["design"]: r for r in s["confirmed_ranking"]["designs"] if r["status"] == "analysed"}
    if s["best"] is not None:
        keys = {n: by_name[n]["key"] for n in (s["best"]["design"], *s["references"]) if n in by_name}
        description = design_config(root / "designs" / keys[s["best"]["design"]]).description
        if "K_lqr" in xr.open_zarr(root / "designs" / keys[s["best"]["design"]], group="reference",
                                   consolidated=False):
            fig_paths.append(out_dir / "gains.png")
            write_file(fig_paths[-1], png_bytes(gain_figure(root, keys, description), 110))
    md = (out_dir / "summary.md").read_text().replace("# sts-reach compare", "# sts-reach tune", 1)
    md += tune_markdown(s) + "".join(f"![{p.stem}]({p.name})\n" for p in fig_paths)
    write_file(out_dir / "summary.md", md)
    summary = json.loads((out_dir / "summary.json").read_text())
    summary["search"] = to_jsonable({k: v for k, v in s.items() if k != "confirmed_ranking"})
    write_file(out_dir / "summary.json", json.dumps(summary, indent=2))
    return [*fig_paths, *paths]
