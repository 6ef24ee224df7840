"""The report of ``sts-reach compare``: ``summary.md`` / ``summary.json`` (the ranking with each
design's metrics, the verdicts on the headline claims, the agreement with the Monte Carlo ranking)
and the figures (the best, the worst and the baseline design's bounds overlaid; the trade-off of the
first two metric groups with the Pareto front). Numbers come from the store's ``ranking`` group."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from storage.store import store_attrs

from ..config import RunConfig
from ..report.files import png_bytes, write_file
from ..report.summary import claims_rows, to_jsonable

DISAGREE_RANKS = 1  # designs whose two ranks differ by this much or more are discussed


def _open(root: Path, group: str) -> xr.Dataset:
    return xr.open_zarr(root, group=group, consolidated=False, chunks=None).load()


def design_config(path: Path) -> RunConfig:
    """The run configuration a design's store was made with."""
    return RunConfig.from_dict(json.loads(store_attrs(path)["config"]))


def _design_claims(root: Path, key: str) -> list[dict[str, Any]]:
    """The design's headline claims on its final bounds (the description's claims)."""
    path = root / "designs" / key
    config = design_config(path)
    groups = {"reference": _open(path, "reference")}
    final = "falsified" if (path / "falsified" / "zarr.json").exists() else "bounds"
    groups[final] = _open(path, final)
    confirmed = json.loads(groups[final].attrs["record"])["converged"] if final == "falsified" else None
    return claims_rows(config.description.claims, groups, confirmed=confirmed)


def _requirements(rk: xr.Dataset, c: int) -> dict[str, dict[str, Any]]:
    """Design ``c``'s verdict, margins and counterexample (parameter → value, or None) on each requirement."""
    params = [str(p) for p in rk["param"].values] if "param" in rk.coords else []
    out = {}
    for r, name in enumerate(str(n) for n in rk["requirement"].values):
        verdict = str(rk["requirement_verdict"].values[c, r])
        if not verdict:
            continue
        cex = rk["counterexample_p"].values[c, r]
        out[name] = {"verdict": verdict, "margin_lower": float(rk["requirement_margin_lower"].values[c, r]),
                     "margin_upper": float(rk["requirement_margin_upper"].values[c, r]),
                     "counterexample": dict(zip(params, cex.tolist())) if np.all(np.isfinite(cex)) else None}
    return out


def comparison_summary(store: str | Path) -> dict[str, Any]:
    """Everything the comparison report states, from the store's root groups and designs."""
    root = Path(store)
    rk, bounds = _open(root, "ranking"), _open(root, "bounds")
    names = [str(n) for n in rk["controller"].values]
    metrics = json.loads(rk.attrs["metrics"])
    ok = rk["status"].values == 0
    rows = []
    for c, name in enumerate(names):
        row = {"design": name, "status": "analysed" if ok[c] else "failed", "reason": str(rk["reason"].values[c]),
               "key": str(bounds["design_key"].values[c]), "rank": int(rk["rank"].values[c]),
               "mc_rank": int(rk["mc_rank"].values[c]), "score": float(rk["score"].values[c]),
               "mc_score": float(rk["mc_score"].values[c]), "confirmed": {1: True, 0: False}.get(int(rk["confirmed"].values[c])),
               "epsilon": float(rk["epsilon"].values[c]), "pareto": bool(rk["pareto"].values[c]),
               "metrics": {m["name"]: float(v) for m, v in zip(metrics, rk["oa_metric"].values[c])},
               "mc_metrics": {m["name"]: float(v) for m, v in zip(metrics, rk["mc_metric"].values[c])},
               "group_scores": {str(g): float(v) for g, v in zip(rk["metric_group"].values, rk["group_score"].values[c])}}
        row["claims"] = _design_claims(root, row["key"]) if ok[c] else []
        row["requirements"] = _requirements(rk, c) if "requirement" in rk.dims else {}
        rows.append(row)
    rows.sort(key=lambda r: (r["rank"] == 0, r["rank"], r["design"]))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.mean(rk["oa_metric"].values / rk["mc_metric"].values, axis=1)  # NaN for a failed design
    median_ratio = float(np.median(ratio[ok])) if ok.any() else float("nan")
    disagree = []
    for c, name in enumerate(names):
        r, m = int(rk["rank"].values[c]), int(rk["mc_rank"].values[c])
        if ok[c] and abs(r - m) >= DISAGREE_RANKS:
            disagree.append({"design": name, "rank": r, "mc_rank": m, "oa_over_mc": float(ratio[c]),
                             "median_oa_over_mc": median_ratio})
    units = {}
    for r in rows:  # each requirement's unit, from a design that answered it
        if r["requirements"]:
            path = root / "designs" / r["key"] / "requirements" / "zarr.json"
            if path.exists():
                specs = json.loads(xr.open_zarr(root / "designs" / r["key"], group="requirements",
                                                consolidated=False).attrs["requirements"])
                units.update({q["name"]: q["unit"] for q in specs if q["name"] not in units})
    return {"designs": rows, "metrics": metrics, "baseline": rk.attrs["baseline"], "combine": rk.attrs["combine"],
            "requirement_units": units,
            "normalise": rk.attrs["normalise"], "normalise_asked": rk.attrs.get("normalise_asked"),
            "spearman": json.loads(rk.attrs["spearman"]),
            "disagreements": disagree,
            "convergence": {"n_samples": rk["n_samples"].values.tolist(),
                            "rank_correlation": rk["rank_correlation_at_n"].values.tolist()},
            "groups": [str(g) for g in rk["metric_group"].values],
            "record": json.loads(bounds.attrs["record"])}


def _display(metric: dict, description, units: dict[str, str]) -> tuple[float, str]:
    """(scale, unit) a metric is shown in: its first component's display unit, or its requirement's unit."""
    if metric.get("requirement"):
        return 1.0, units.get(metric["requirement"], "")
    comp = description.components[metric["variable"]]
    return comp.display(comp.names.index(metric["components"][0]))


def _fmt(v: float, digits: int = 4) -> str:
    return "—" if not np.isfinite(v) else f"{v:.{digits}g}"


def _scale_text(summary: dict[str, Any]) -> str:
    how, base = summary["normalise"], summary["baseline"]
    margins = any(m.get("requirement") for m in summary["metrics"])
    if how == "baseline" and margins:
        return (f"each worst-case deviation divided by the baseline design's ({base}: 1 in it), each requirement's "
                f"shortfall by the magnitude of {base}'s (−1 where {base} satisfies it with room, +1 where it does not)")
    if how == "baseline":
        return f"each metric divided by the baseline design's ({base}), so that {base} scores 1"
    if how == "best":
        fell = f" (the baseline design {base} has no metrics)" if summary.get("normalise_asked") == "baseline" else ""
        return f"each metric divided by the best design's value of it, so that 1 is the best in every metric{fell}"
    return "the metrics in their own units, not normalised (compare.normalise = \"none\")"


def _why(d: dict[str, Any]) -> str:
    wider = d["oa_over_mc"] > d["median_oa_over_mc"]
    lower = d["rank"] > d["mc_rank"]
    if wider == lower:
        return (f"its bounds exceed its hull by {'more' if wider else 'less'} than the median design's, so they rank it "
                f"{'lower' if lower else 'higher'}")
    return ("not the margin (it points the other way): the scores are close, and each ranking is normalised by its own "
            "baseline values")


def comparison_markdown(summary: dict[str, Any], description) -> str:
    rows = summary["designs"]
    ok = [r for r in rows if r["status"] == "analysed"]
    failed = [r for r in rows if r["status"] != "analysed"]
    unconfirmed = [r["design"] for r in ok if r["confirmed"] is False]
    unchecked = [r["design"] for r in ok if r["confirmed"] is None]
    sp = summary["spearman"]
    lines = ["# sts-reach compare", ""]
    lines.append(f"**{len(ok)} of {len(rows)} designs analysed**" + (
        f"; **failed: {', '.join(r['design'] for r in failed)}** (reasons below)" if failed else "") + ".")
    if unconfirmed:
        lines.append("**Bounds NOT confirmed** (known trajectories still leave them) for: " + ", ".join(unconfirmed) + ".")
    if unchecked:
        lines.append("**Bounds not checked** (the refinement is off, so no search for trajectories leaving them) for: "
                     + ", ".join(unchecked) + ".")
    if not unconfirmed and not unchecked:
        lines.append("Every analysed design's final bounds contain every known trajectory.")
    violating = [f"{r['design']} ({', '.join(n for n, q in r['requirements'].items() if q['verdict'] == 'violated')})"
                 for r in ok if any(q["verdict"] == "violated" for q in r["requirements"].values())]
    if violating:
        lines.append("**Designs that violate a requirement** (a simulated trajectory does; the counterexamples "
                     "below): " + "; ".join(violating) + ".")
    if ok:
        best = ok[0]
        lines.append(f"Most robust by the over-approximation: **{best['design']}** (score {best['score']:.4g}; "
                     f"{_scale_text(summary)}).")
    lines.append(f"Rank correlation with the Monte Carlo hull's ranking: Spearman ρ = {_fmt(sp['rho'], 3)} "
                 f"(p = {_fmt(sp['p_value'], 2)}, {sp['n']} designs).")
    lines += ["", "## Ranking", "",
              f"Score: the {'weighted mean' if summary['combine'] == 'sum' else 'weighted max'} of the metrics, "
              f"{_scale_text(summary)}. Metrics: " + ("worst-case deviations from the reference and " if any(
                  not m.get("requirement") for m in summary["metrics"]) and any(
                  m.get("requirement") for m in summary["metrics"]) else "") + (
                  "requirements' shortfalls (the negated margin of the bounds: below 0, the bounds satisfy it)"
                  if any(m.get("requirement") for m in summary["metrics"]) else "worst-case deviation from the reference")
              + ", read off the final bounds.", ""]
    heads = []
    units = summary.get("requirement_units", {})
    for m in summary["metrics"]:
        _, unit = _display(m, description, units)
        shortfall = m.get("requirement") and m["name"] != f"shortfall of {m['requirement']}"
        heads.append(f"{m['name']} (shortfall of {m['requirement']!r}) [{unit}]" if shortfall else f"{m['name']} [{unit}]")
    lines.append("| rank | design | score | " + " | ".join(heads) + " | MC rank | confirmed | ε | Pareto |")
    lines.append("|---" * (7 + len(heads)) + "|")
    for r in rows:
        vals = []
        for m in summary["metrics"]:
            scale, _ = _display(m, description, units)
            vals.append(_fmt(r["metrics"][m["name"]] * scale))
        lines.append(f"| {r['rank'] or '—'} | {r['design']} | {_fmt(r['score'])} | " + " | ".join(vals)
                     + f" | {r['mc_rank'] or '—'} | "
                     + ({True: "yes", False: "NO", None: "not checked"}[r["confirmed"]] if r["status"] == "analysed"
                        else "failed")
                     + f" | {_fmt(r['epsilon'], 3)} | {'yes' if r['pareto'] else ''} |")
    lines += ["", "## Over-approximation against the Monte Carlo hull", ""]
    lines.append(f"Spearman ρ = {_fmt(sp['rho'], 3)} between the ranking by the over-approximation and the ranking "
                 "by the hull of the sampled trajectories (P_b and P_s) of the same designs, with the same metrics.")
    if summary["disagreements"]:
        lines += ["", f"Designs whose ranks differ by {DISAGREE_RANKS} or more:", "",
                  "| design | rank | MC rank | over-approximation / hull (mean over metrics) | why |",
                  "|---|---|---|---|---|"]
        for d in summary["disagreements"]:
            lines.append(f"| {d['design']} | {d['rank']} | {d['mc_rank']} | {d['oa_over_mc']:.3f} "
                         f"(median {d['median_oa_over_mc']:.3f}) | {_why(d)} |")
        lines += ["", "The over-approximation adds to the sampled spread what Proposition 1 and the refinement find "
                  "beyond it (the vertices, the witnesses); a design where that margin is larger than for the others "
                  "is ranked lower by its bounds than by its samples."]
    else:
        lines.append(f"No design's two ranks differ by {DISAGREE_RANKS} or more.")
    conv = summary["convergence"]
    if len(conv["n_samples"]) > 1:
        lines += ["", "## The ranking against the sample count", "",
                  "Spearman ρ of the ranking from the first N samples of P_b with the ranking from all of them (sampled "
                  "over-approximations, before the refinement):", "", "| N | ρ |", "|---|---|"]
        lines += [f"| {n} | {_fmt(r, 4)} |" for n, r in zip(conv["n_samples"], conv["rank_correlation"])]
    reqs = list(dict.fromkeys(n for r in ok for n in r["requirements"]))
    if reqs:
        lines += ["", "## Requirements per design", "",
                  "Each design's verdict on each requirement (holds: its final bounds satisfy it; violated: a simulated "
                  "trajectory does not; undecided: neither) and the margins from its bounds and from its trajectories, "
                  "in the requirement's unit.", "",
                  "| design | " + " | ".join(f"{n} [{units.get(n, '')}]" for n in reqs) + " |",
                  "|---" * (1 + len(reqs)) + "|"]
        for r in ok:
            cells = []
            for n in reqs:
                q = r["requirements"].get(n)
                cells.append("—" if q is None else f"**{q['verdict']}** ({_fmt(q['margin_lower'], 3)} / "
                             f"{_fmt(q['margin_upper'], 3)})")
            lines.append(f"| {r['design']} | " + " | ".join(cells) + " |")
        cex = [(r["design"], n, q["counterexample"]) for r in ok for n, q in r["requirements"].items()
               if q["counterexample"]]
        if cex:
            lines += ["", "Counterexamples (the parameters of a simulated trajectory that violates the requirement):", ""]
            lines += [f"- **{d}**, {n!r}: " + ", ".join(f"{k} = {v:.4g}" for k, v in p.items()) for d, n, p in cex]
    claims = [c["claim"] for c in ok[0]["claims"]] if ok else []
    if claims:
        lines += ["", "## Headline claims per design", "",
                  "The description's claims, each read off the design's own final bounds.", "",
                  "| design | " + " | ".join(claims) + " |", "|---" * (1 + len(claims)) + "|"]
        for r in ok:
            verdict = {c["claim"]: c["holds"] for c in r["claims"]}
            cells = ["yes" if verdict.get(c) is True else "no" if verdict.get(c) is False else str(verdict.get(c, "—"))
                     for c in claims]
            lines.append(f"| {r['design']} | " + " | ".join(cells) + " |")
    if failed:
        lines += ["", "## Failed designs", ""] + [f"- **{r['design']}**: {r['reason']}" for r in failed]
    rec = summary["record"]
    lines += ["", "## Work per design (this run)", "", "| design | chunks computed | bounds and refinement [s] |",
              "|---|---|---|"]
    for name, d in rec.items():
        chunks = sum(d.get("computed_chunks", {}).values())
        lines.append(f"| {name} | {chunks} | {_fmt(d.get('seconds', float('nan')), 3)} |")
    return "\n".join(lines) + "\n"


def comparison_report(store: str | Path, out_dir: Path) -> list[Path]:
    """Write ``summary.md``, ``summary.json`` and the figures of a comparison store into ``out_dir``."""
    from ..report import figures as F

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    root = Path(store)
    summary = comparison_summary(root)
    pool = json.loads(_open(root, "bounds").attrs["pool"])
    ok = [r for r in summary["designs"] if r["status"] == "analysed"]
    key = ok[0]["key"] if ok else None
    paths = []
    if key is not None:
        description = design_config(root / "designs" / key).description
        md = comparison_markdown(summary, description)
        shown = list(dict.fromkeys([ok[0]["design"], ok[-1]["design"]]
                                   + ([pool["baseline"]] if any(r["design"] == pool["baseline"] for r in ok) else [])))
        bounds = _open(root, "bounds")
        wanted: dict[str, list[str]] = {}
        for m in summary["metrics"]:
            if m.get("requirement"):
                continue
            wanted.setdefault(m["variable"], [])
            wanted[m["variable"]] += [c for c in m["components"] if c not in wanted[m["variable"]]]
        for sym, comps in wanted.items():
            fig = F.comparison_bounds_figure(bounds, sym, description.components[sym], shown, select=comps,
                                             title="final over-approximations: the best, the worst and the baseline design")
            paths.append(out_dir / f"compare_{sym}.png")
            write_file(paths[-1], png_bytes(fig, 110))
        if len(summary["groups"]) >= 2:
            fig = F.tradeoff_figure(_open(root, "ranking"))
            paths.append(out_dir / "tradeoff.png")
            write_file(paths[-1], png_bytes(fig, 110))
        md += "\n## Figures\n\n" + "\n".join(f"![{p.stem}]({p.name})" for p in paths) + "\n"
    else:
        md = "# sts-reach compare\n\n**No design could be analysed.**\n\n" + "\n".join(
            f"- **{r['design']}**: {r['reason']}" for r in summary["designs"]) + "\n"
    write_file(out_dir / "summary.json", json.dumps(to_jsonable(summary), indent=2))
    write_file(out_dir / "summary.md", md)
    return [*paths, out_dir / "summary.md", out_dir / "summary.json"]
