"""Writing the report: the figures as PNG, and
``summary.json`` + ``summary.md``. The numbers come from :mod:`workflow.report.summary` (the engine's
containment, claims and Proposition 1's d), the figures from :mod:`workflow.report.figures`; this module
only saves and writes.

:func:`run_report` reads a finished run's store; :func:`write_report` takes its groups as xarray
Datasets (as stored, see ``storage/schema.py``: angles in radians) and writes into ``out_dir``:

- ``states.png``, ``outputs.png``, ``inputs.png``: the over-approximations [r̲(t), r̄(t)] of x, y, u,
  one panel per component, labelled from the problem description;
- for the STS system only (the paper's figures): ``com_position.png``, ``com_velocity.png`` (the boxes
  of [r^y] on (xCoM, yCoM) and (ẋCoM, ẏCoM) at t = 0, 1.75, 3.5 s) and ``dzeta_effect.png`` (zoom on
  the ẏCoM bounds where the compensation dⁱ(t) of Proposition 1 switches);
- ``falsification.png``: time spent and J_F(t) per time step (only when falsification information
  is given);
- ``convergence.png``: the over-approximation against the number of samples (when stored).
"""

from __future__ import annotations

import json
import pickle
import time as _time
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from sts_core.description import SYMBOLS, Components, ProblemDescription
from storage.store import open_group, store_attrs

from . import figures as F
from .files import DPI, png_bytes, write_file
from . import summary as S
from .summary import drawn_indices  # noqa: F401 (re-exported: the report's choice of drawn trajectories)

__all__ = ["write_report", "run_report", "readable_store", "drawn_indices", "figure_captions", "PAPER_TIMINGS_H"]


# The paper's timings (section "Numerical application"), printed beside ours for the STS system only.
PAPER_TIMINGS_H = {"total": 5.9, "sensitivities (500 samples)": 1.05, "S^x bounds and r^x": 1.92,
                   "S^y bounds and r^y": 1.89, "S^u bounds and r^u": 1.03}

_CAPTIONS = {
    "states.png": ("fig:State", "state over-approximations [r^x(t)], one panel per state"),
    "outputs.png": ("fig:Output", "output over-approximations [r^y(t)], one panel per output"),
    "com_position.png": ("fig:CoMposition", "boxes of [r^y] on (xCoM, yCoM) at t = 0, 1.75, 3.5 s"),
    "com_velocity.png": ("fig:CoMvelocity", "boxes of [r^y] on (dxCoM, dyCoM) at t = 0, 1.75, 3.5 s"),
    "inputs.png": ("fig:Input", "input over-approximations [r^u(t)], one panel per input"),
    "falsification.png": ("fig:FalsificationMetrics", "falsification time and cost J_F(t) per time step"),
    "dzeta_effect.png": ("fig:CorrectionFactorVyCoMDetail", "effect of d^i_j(t) on the dyCoM bounds (zoom)"),
    "convergence.png": (None, "width of the over-approximation and box corners leaving it against the number "
                              "of samples N"),
    "sensitivity.png": (None, "which parameter matters for each state, output and input, and when: the DGSM "
                              "bound on its total Sobol index over time"),
    "active_subspace.png": (None, "active subspace of the scaled sensitivities over the whole motion: spectrum and "
                                  "first direction"),
    "requirements.png": (None, "each requirement not shown to hold: its signal, limits, final bounds and its "
                               "counterexample (or the simulated trajectory nearest to violating it)"),
}


def figure_captions(paper: bool) -> dict[str, str]:
    """File → caption; with the paper's figure label for the STS system."""
    return {k: (f"{label} — {text}" if paper and label else text) for k, (label, text) in _CAPTIONS.items()}


FIGURES = figure_captions(True)


def _fmt(v: Any, digits: int = 4) -> str:
    import math

    if v is None:
        return "—"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if not math.isfinite(v):
            return "—"
        return f"{v:.{digits}g}"
    if isinstance(v, (list, tuple)):
        return "(" + ", ".join(_fmt(x, digits) for x in v) + ")"
    if isinstance(v, Mapping):
        return ", ".join(f"{k}: {_fmt(x, digits)}" for k, x in v.items())
    return str(v).replace("|", "\\|")


class _Drawing:
    """The report's PNG files: each figure drawn here, or (with an executor) as a task while the next is
    built, the bytes written here by :meth:`finish`."""

    def __init__(self, executor=None) -> None:
        self.executor, self.pending = executor, []

    def save(self, fig: Figure, path: Path) -> Path:
        waiting = getattr(self.executor, "waiting", None)
        if self.executor is None or (waiting is not None and waiting([h for _, h in self.pending])):
            write_file(path, png_bytes(fig))  # here: no executor, or every worker has a figure queued
        else:
            from ..run.tasks import render_png

            # pickled here, before this thread touches the figure again (dask would pickle it in its own thread)
            self.pending.append((path, self.executor.submit(render_png, pickle.dumps(fig), DPI)))
        return path

    def save_built(self, build: Callable[..., dict[str, Figure]], args: tuple, out_dir: Path) -> list[Path]:
        """The figures ``build(*args)`` returns (file name → Figure), built and drawn in one task (with an
        executor; its inputs then travel instead of the figures) or here."""
        if self.executor is None:
            return [self.save(fig, out_dir / name) for name, fig in build(*args).items()]
        from ..run.tasks import render_built

        handle = self.executor.submit(render_built, build, args, DPI)
        self.pending.append((out_dir, handle))
        return [out_dir / name for name in build.files(*args)]

    def finish(self) -> None:
        for path, handle in self.pending:
            result = self.executor.result(handle)
            if isinstance(result, dict):  # several figures of one task (save_built)
                for name, png in result.items():
                    write_file(path / name, png)
            else:
                write_file(path, result)
        self.pending = []


class _SensitivityFigures:
    """The sensitivity group's figures (file name → Figure): the heat maps of the DGSM bound on the total
    index of every component of x, y and u, and the active subspace. Called with the store's path (on a
    worker: the group travels as a path, not as 2 MB) or the group itself."""

    TITLE = ("Which parameter matters, and when: the DGSM bound on the total Sobol index of each state, output and "
             "input (P_b, N = {n})")

    def __call__(self, sensitivity: xr.Dataset | str, comps: Mapping[str, Components]) -> dict[str, Figure]:
        if not isinstance(sensitivity, xr.Dataset):
            sensitivity = open_group(sensitivity, "sensitivity").load()
        return {"sensitivity.png": F.sensitivity_figure(sensitivity, comps,
                                                        title=self.TITLE.format(n=sensitivity.attrs["n_samples"])),
                "active_subspace.png": F.active_subspace_figure(sensitivity, comps["p"])}

    @staticmethod
    def files(*_args) -> list[str]:
        return ["sensitivity.png", "active_subspace.png"]


def _sts_components() -> dict[str, Components]:
    from sts_core.systems.sts import plugin as sts

    return {"x": sts.STATES, "y": sts.OUTPUTS, "u": sts.INPUTS, "p": sts.PARAMETERS}


# ----------------------------------------------------------------------------------------------
# Markdown


def _markdown(summary: dict[str, Any], paper: bool) -> tuple[str, str, str]:
    """summary.md in three parts: what was asked (verdict, requirements, final bounds, claims), the method's
    diagnostics (containment of the sampled bounds, timings, falsification), the figures and notes."""
    L = ["# sts-reach report", ""]
    for line in summary.get("verdict") or []:
        L += [line, ""]
    repairs = [f"{g} chunk(s) {', '.join(map(str, r['chunks']))} ({r['at']}, found by "
               f"{'reading them back' if r['found_by'] == 'verified' else 'their file sizes'})"
               for g, log in (summary.get("repairs") or {}).items() for r in log]
    if repairs:
        L += ["**Repaired**: damaged data found and computed again: " + "; ".join(repairs) + ".", ""]
    L += requirements_markdown(summary.get("requirements"))
    L += final_bounds_markdown(summary.get("final_bounds"))
    claims = summary.get("claims") or []
    L += ["## Claims", ""]
    if paper:
        L += ["Headline results beside the paper's (Narvaez-Aroche et al., DSCC 2018). Angles in degrees. "
              "`verdict` applies the stated criterion (see `sts_core.systems.sts.claims`); a claim that does not hold needs an "
              "explanation, not a tolerance.", ""]
    elif claims:
        L += ["Headline claims of the system, each with the criterion it is checked by.", ""]
    else:
        L += [f"The system `{summary.get('system', '')}` states no headline claims: the report gives its bounds, "
              "their containment and the trust in them.", ""]
    if claims:
        extra = [k for k in ("units", "criterion", "note") if any(k in r for r in claims)]
        head = ["claim", "paper", "ours", "verdict"] + extra
        L += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in claims:
            cells = [_fmt(r.get("ours_text")) if k == "ours" and r.get("ours_text")
                     else _fmt(r.get("holds" if k == "verdict" else k)) for k in head]
            L.append("| " + " | ".join(cells) + " |")
        L.append("")
    asked, L = L, []
    c = summary.get("containment") or {}
    if c:
        L += ["## Containment of the sampled bounds, before the refinement", ""]
        L += ["Of the validation trajectories (P_s): the fraction of (sample, time, component) points inside the "
              "sampled over-approximation (the `bounds` group, Proposition 1 on P_b's sensitivity bounds, before any "
              "refinement widened it), and the ratio of its width to the hull of those trajectories (1: as tight as "
              "the samples; more: the bounds also cover what these samples do not reach, e.g. the box's corners).",
              ""]
        head = ["quantity", "samples", "fraction inside", "trajectories inside", "points outside"]
        L += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        blocks = [("", c)] + ([("box corners: ", c["corners"])] if isinstance(c.get("corners"), Mapping) else [])
        for prefix, block in blocks:
            for sym in ("x", "y", "u"):
                e = block.get(sym)
                if isinstance(e, Mapping):
                    L.append("| " + " | ".join([prefix + sym, _fmt(e.get("n_samples")), _fmt(e.get("fraction_inside"), 6),
                                                _fmt(e.get("trajectories_inside"), 6), _fmt(e.get("n_outside"))]) + " |")
        L.append("")
        comp_rows = []
        for sym in ("x", "y", "u"):
            e = c.get(sym)
            if not isinstance(e, Mapping):
                continue
            per = e.get("fraction_inside_per_component")
            med, mx = e.get("width_ratio_median"), e.get("width_ratio_max")
            names = list(per) if isinstance(per, Mapping) else list(med) if isinstance(med, Mapping) else []
            for k, name in enumerate(names):
                def pick(v):
                    if isinstance(v, Mapping):
                        return v.get(name)
                    if isinstance(v, (list, tuple)) and k < len(v):
                        return v[k]
                    return None
                comp_rows.append(f"| {sym} | {name} | {_fmt(pick(per), 6)} | {_fmt(pick(med), 3)} | {_fmt(pick(mx), 3)} |")
        if comp_rows:
            L += ["| quantity | component | fraction inside | width ratio (median over t) | width ratio (max over t) |",
                  "|---|---|---|---|---|"] + comp_rows + [""]
        if c.get("n_failed_samples"):
            L += [f"{c['n_failed_samples']} validation sample(s) failed to integrate and are excluded (counted).", ""]
    t = summary.get("timings")
    L += ["## Timings", ""]
    if t:
        L += ["| stage | seconds |", "|---|---|"]
        for k, v in (t.items() if isinstance(t, Mapping) else []):
            L.append(f"| {k} | {_fmt(v)} |")
        L.append("")
    else:
        L += ["No timings given.", ""]
    if paper:
        L += ["Paper (4-core 2.7 GHz workstation, Matlab): "
              + ", ".join(f"{k} {v} h" for k, v in PAPER_TIMINGS_H.items()) + ".", ""]
    f = summary.get("falsification")
    L += ["## Falsification", ""]
    if f and f.get("ran"):
        L += [f"{f.get('n_rounds')} round(s); min J_F over t per round: {_fmt(f.get('J_F_min'))}. "
              "A negative J_F means a sensitivity outside the sampled bounds was found (the bounds were widened).", ""]
    else:
        L += ["Falsification information not given: `falsification.png` not written.", ""]
    diagnostics, L = L, ["## Figures", ""]
    captions = figure_captions(paper)
    for name in summary.get("figures", []):
        L.append(f"- `{name}` — {captions.get(name, '')}")
    notes = summary.get("notes") or []
    if notes:
        L += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    return "\n".join(asked) + "\n", "\n".join(diagnostics) + "\n", "\n".join(L) + "\n"




DIAGNOSTICS = ("## Diagnostics of the method\n\nHow far to trust the answers above, and what the method did to reach "
               "them; each part names the bounds it describes: the sampled ones (Proposition 1 on P_b's sensitivity "
               "bounds), or the final ones after the refinement.\n")


def _demoted(text: str) -> str:
    """Each heading one level down: a section of the diagnostics."""
    import re

    return re.sub(r"^(#{2,3}) ", r"#\1 ", text, flags=re.M)


def final_bounds_markdown(rows: list[dict] | None) -> list[str]:
    """The report's table of the final bounds: at t_f beside the nominal, and the widest over the motion."""
    if not rows:
        return []
    L = ["## The final bounds", "",
         "The final over-approximation, the bounds the verdict above speaks of (the refined ones when the "
         f"refinement ran), in display units: at t_f = {rows[0]['t_f']:g} s beside the nominal trajectory (every "
         "parameter at its nominal value), and its largest width over the motion.", "",
         "| quantity | component | nominal at t_f | lower at t_f | upper at t_f | width at t_f | largest width (at t) |",
         "|---|---|---|---|---|---|---|"]
    for r in rows:
        unit = "" if r["unit"] in ("1", "") else f" {r['unit']}"

        def cell(v):  # a value 1e-9 of the widest bound from zero is the integration's zero (x̂'s 1e-17 rad/s)
            return "—" if v is None else _fmt(0.0 if abs(v) <= 1e-9 * r["width_max"] else v) + unit

        L.append(f"| {r['symbol']} | {r['component']} | {cell(r['nominal_t_f'])} | {cell(r['lower_t_f'])} | "
                 f"{cell(r['upper_t_f'])} | {cell(r['width_t_f'])} | {cell(r['width_max'])} (t = {r['t_width_max']:g} s) |")
    return L + [""]


def requirements_markdown(rows: list[dict] | None) -> list[str]:
    """The report's requirements section: a table of the verdicts, margins, holdout bounds and counterexamples."""
    if not rows:
        return []
    counts = {v: sum(r["verdict"] == v for r in rows) for v in ("holds", "violated", "undecided")}
    L = ["## Requirements", "",
         f"{counts['holds']} hold, {counts['violated']} violated, {counts['undecided']} undecided. **holds**: the final "
         "bounds satisfy it at every time it asks about (as strong as the bounds: evidence, not proof); **violated**: "
         "a simulated trajectory does not, beyond its integration error (the counterexample); **undecided**: the bounds "
         "cross the limit and no trajectory found does. The margin is the robustness (positive: satisfied) in the "
         "requirement's unit: from the bounds (the least any trajectory inside them can have) and from the simulated "
         "trajectories (the least found); the worst case over the box lies between the two. ε: the probability that a "
         "new trajectory from the box violates it is at most ε, with confidence 1 − β, from the k of M validation "
         "trajectories (P_s) that do.", "",
         "| requirement | verdict | margin: bounds / trajectories | decided at | ε (k of M) | counterexample or "
         "nearest trajectory |", "|---|---|---|---|---|---|"]
    for r in rows:
        cex = r.get("counterexample")
        where = (", ".join(f"{k} = {v:.4g}" for k, v in cex.items()) + f" ({r['nearest_source']})" if cex
                 else f"nearest: {r['nearest_source']}" if r["nearest_source"] else "—")
        search = f"; search: {r['simulations']} simulations" if r["simulations"] else ""
        unit = "" if r["unit"] == "1" else f" {r['unit']}"
        L.append(f"| **{_fmt(r['name'])}**: {_fmt(r['text'])} | **{r['verdict']}** | {_fmt(r['margin_lower'])} / "
                 f"{_fmt(r['margin_upper'])}{unit} | t = {r['time']:g} s | {_fmt(r['epsilon'], 3)} "
                 f"({r['k_validation']} of {r['M']}) | {where}{search} |")
    return L + [""]


def _pct(v: float | None) -> str:
    return "—" if v is None else f"{100 * v:.3g} %"


def trust_markdown(trust: dict[str, Any], convergence: dict[str, Any] | None,
                   guaranteed: dict[str, Any] | None = None) -> str:
    L = ["", "## Trust in the bounds", ""] + S.verdict_lines(trust) + [""]
    if trust["refined"]:
        L += [f"Containment tolerance: inside when r̲ − tol ≤ v ≤ r̄ + tol, tol = {trust['tolerance']['atol']:g} + "
              f"{trust['tolerance']['rtol']:g}·max(|r̲|, |r̄|) (the integration error of the trajectories). "
              f"{trust['n_widened_entries']} of {trust['n_entries']} sensitivity-bound entries were widened; the final "
              "over-approximation is " + ", ".join(f"{s} {100 * (v - 1):+.2f} %" for s, v in trust.get("widening", {}).items())
              + " wider than the sampled one (median over components of the mean width)."
              + (" P_s trajectories left the refined bounds and fed the loop: the final bounds are the hull of the "
                 "held-out ones and the refined ones." if trust["holdout_fed"] else ""), "",
              "| round | phase | witnesses (by set) | segment points | search points | entries widened | vertices | time [s] |",
              "|---|---|---|---|---|---|---|---|"]
        for r in trust["per_round"]:
            w = ", ".join(f"{k} {v}" for k, v in r["witnesses"].items()) or "none"
            L.append(f"| {r['index'] + 1} | {r['phase']} | {r['n_witnesses']} ({w}) | {r['n_segment_points']} | "
                     f"{r['n_search_points']} | {r['n_widened']} | {r['n_vertices']} | {r['time']:.2f} |")
        L.append("")
    if convergence:
        L += ["## Convergence in the number of samples", "",
              "Proposition 1 from the first N samples of P_b: the mean width of the over-approximation relative "
              "to that from all of them (median over components), and the box corners leaving it somewhere.", "",
              "| N | width x | width y | width u | corners leaving x | y | u | any |", "|---|---|---|---|---|---|---|---|"]
        for row in convergence["rows"]:
            L.append(f"| {row['N']} | " + " | ".join(f"{row['width_' + s]:.4f}" for s, _ in SYMBOLS) + " | "
                     + " | ".join(_pct(row.get(f"corners_leaving_{s}")) for s in ("x", "y", "u", "any")) + " |")
        L.append("")
    if guaranteed:
        ratios = ", ".join(f"{k} s: {'∞' if v is None else f'{v:.3g}'}" for k, v in guaranteed["width_ratio_at"].items())
        L += ["## A sound bound of the sensitivities, side by side", "",
              f"Validated interval integration of [x; S^x] over the whole box (`sts_core.guaranteed`): finite until "
              f"t = {guaranteed['finite_until_s']:g} s ({guaranteed['message']}), {guaranteed['n_steps']} verified "
              f"steps in {guaranteed['elapsed_s']:.2f} s. Its S^x width over the sampled width (median over "
              f"entries): {ratios}. Where it is infinite it bounds nothing; the sampled bounds above are not sound.", ""]
    return "\n".join(L) + "\n"


def _pct_share(v: float | None) -> str:
    return "—" if v is None else f"{100 * v:.1f} %"


def _drivers(params: list[dict]) -> str:
    return ", ".join(f"{q['param']} ({_pct_share(q.get('width_share'))}; S^T ≤ {_fmt(q['total_upper'], 3)}; "
                     f"S ≥ {_fmt(q['first_lower'], 3)})" if "width_share" in q else
                     f"{q['param']} (S^T ≤ {_fmt(q['total_upper'], 3)}; S ≥ {_fmt(q['first_lower'], 3)})"
                     for q in params)


def sensitivity_markdown(sec: Mapping[str, Any], comps: Mapping[str, Components]) -> str:
    """The report's section on which parameter matters (:func:`workflow.run.importance.summary`)."""
    L = ["", "## Which parameter matters, and when", "",
         f"Global sensitivity analysis of the exact sensitivities of P_b (N = {sec['n_samples']}; the store's "
         "`sensitivity` group). For p_j uniform on [a_j, b_j]: its total Sobol index in v(t) is at most "
         "S^T ≤ (b_j − a_j)² E[(∂v/∂p_j)²] / (π² Var v) (the DGSM bound), its first-order index at least "
         "S ≥ ρ²(v, p_j) (the squared correlation); its share of the width is its term of the bound "
         "Σ_j (b_j − a_j)(max(|S̲_j|, |S̄_j|) + 2|d_j|) of the width of Proposition 1 "
         f"(from the {sec['bounds_from']} sensitivity bounds).", ""]
    if sec.get("claims"):
        L += ["### The requirements and headline claims", "", "| requirement or claim | read at | dominant parameters (share of the width; S^T ≤; S ≥) |",
              "|---|---|---|"]
        for c in sec["claims"]:
            L.append(f"| {_fmt(c['claim'])} | {c['component']} at t = {c['t']:g} s | {_drivers(c['parameters'])} |")
        L.append("")
    L += [f"### At t_f = {sec['t_f']:g} s: the three largest bounds on the total index", "",
          "| quantity | component | parameters (S^T ≤; S ≥) |", "|---|---|---|"]
    for sym, per in sec["at_tf"].items():
        for name, params in per.items():
            L.append(f"| {sym} | {name} | {_drivers(params)} |")
    L.append("")
    quarters = sec["phases"]["x"][0]["phases"] if sec["phases"].get("x") else []
    if quarters:
        L += ["### When: the parameter of the largest mean bound on the total index in each part of the motion", "",
              "| quantity | component | " + " | ".join(f"{q['t'][0]:g}–{q['t'][1]:g} s" for q in quarters) + " |",
              "|---|---|" + "---|" * len(quarters)]
        for sym, rows in sec["phases"].items():
            for row in rows:
                L.append(f"| {sym} | {row['component']} | " + " | ".join(
                    "—" if q["param"] is None else f"{q['param']} ({_fmt(q['total_upper'], 2)})" for q in row["phases"])
                    + " |")
        L.append("")
    L += ["### Over the whole motion: active subspace and collinearity", "",
          "C = E[S̃ᵀS̃] over P_b and time, S̃ = diag(1/σ) S diag(b − a) (σ_i the spread of component i). A set of "
          "parameters whose collinearity index reaches "
          f"{_fmt(sec['collinearity_threshold'])} cannot be told apart from the motion (Brun et al. 2001): a change of "
          "one parameter's effect is compensated, to within 1/γ, by the others'.", "",
          "| quantity | first eigenvalue's share | first direction | smallest sets that cannot be told apart (γ) |",
          "|---|---|---|---|"]
    for sym, a in sec["active_subspace"].items():
        sets = sec["collinear_sets"].get(sym, [])
        shown = "; ".join(f"{{{', '.join(s['params'])}}} ({_fmt(s['collinearity'], 3)})" for s in sets[:4])
        more = f"; and {len(sets) - 4} more" if len(sets) > 4 else ""
        L.append(f"| {sym} | {_pct_share(a['share_first'])} | "
                 + ", ".join(f"{w['param']} {w['weight']:+.2f}" for w in a["first_vector"]) + " | "
                 + (shown + more if sets else "none: every set is identifiable") + " |")
    return "\n".join(L) + "\n"


_HARDER_TITLES = {"corners_in_bounds": "the box corners in the sampled bounds",
                  "corners_in_falsified": "the box corners in the falsified bounds",
                  "validation_in_falsified": "the validation set P_s in the falsified bounds"}


def _harder_markdown(harder: Mapping[str, Any]) -> str:
    """The harder validation sets: sampled bounds are not guaranteed, so corners may leave them."""
    lines = ["", "## Harder validation sets", "",
             "| set | quantity | points outside | trajectories wholly inside | worst excess / bound width |",
             "|---|---|---|---|---|"]
    for key, per in harder.items():
        for sym, c in per.items():
            frac, traj, worst = c.get("fraction_inside"), c.get("trajectories_inside"), c.get("worst_excess_relative")
            lines.append(f"| {_HARDER_TITLES.get(key, key)} | {sym} | "
                         f"{'—' if frac is None else f'{1 - frac:.2e}'} | "
                         f"{'—' if traj is None else f'{100 * traj:.1f} %'} | "
                         f"{'—' if worst is None else f'{worst:.2e}'} |")
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------------
# Writing


def write_report(groups: dict[str, xr.Dataset], out_dir: Path, *, claims: list[dict] | None = None,
                 containment: dict | None = None, falsification: Any = None,
                 timings: dict | None = None, max_drawn: int = 200,
                 dzeta_window: tuple[float, float] | str = (0.55, 0.70),
                 validation_counts: tuple[int, int] | None = None, verdict: list[str] | None = None,
                 description: ProblemDescription | None = None, tolerance: Mapping[str, float] | None = None,
                 trust: dict | None = None, convergence: dict | None = None, guaranteed: dict | None = None,
                 harder: dict | Callable[[], dict] | None = None, extra: dict | None = None,
                 sensitivity: xr.Dataset | None = None, requirements: xr.Dataset | None = None, executor=None,
                 drawing: _Drawing | None = None, sent: list[Path] | None = None) -> list[Path]:
    """Write every figure (PNG), ``summary.json`` and ``summary.md`` into ``out_dir``; return the paths.

    ``groups``: group name → xarray Dataset as stored ("reference", "bounds", "validation"; optionally
    "falsified", "corners"). ``description``: the problem (default: the STS system's labels and
    claims). ``claims``: rows {claim, paper, ours, holds} (else the description's claims on the final
    bounds, :func:`workflow.report.summary.claims_rows`). ``containment``: {"x"|"y"|"u": Containment.to_dict()}
    (else :func:`workflow.report.summary.containment_section` of the validation group, with ``tolerance``
    {rtol, atol}). ``falsification``: a ``Falsification`` or a dict (see
    :func:`workflow.report.summary.falsification_rounds`); without it ``falsification.png`` is skipped (said
    in the summary). ``timings``: stage → seconds. ``max_drawn``: validation trajectories drawn per
    time-series panel (those leaving the bounds always first). ``dzeta_window``: (t0, t1) in s, or
    "auto". ``validation_counts``: (samples, failed) of the whole validation set when
    ``groups["validation"]`` holds only a subset of it for the figures (then ``containment`` must be
    given, computed over the whole set). ``trust``, ``convergence``, ``guaranteed``, ``harder``: the
    store's sections (:mod:`workflow.report.summary`), written to both summaries (``harder`` may be a function
    that returns it, called once the figures are drawing); ``extra``: further
    summary.json keys. ``sensitivity``: the store's ``sensitivity`` group (its figures and section).
    ``executor`` (:mod:`workflow.run.executors`): draw the PNGs as its tasks. ``drawing`` and ``sent``: the
    caller's drawing and the sensitivity figures it has sent already (:func:`run_report`).
    """
    t_start = _time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if "reference" not in groups and "bounds" not in groups:
        raise ValueError("write_report: need at least the 'reference' or 'bounds' group")
    tol = dict(tolerance or {"rtol": 0.0, "atol": 0.0})
    d = S.report_data(groups)
    notes: list[str] = []
    paths: list[Path] = []
    drawing = drawing or _Drawing(executor)
    _save = drawing.save
    n_valid = d.values["x"].shape[0] if d.values["x"] is not None else 0
    n_loaded = n_valid
    if validation_counts is not None:
        if containment is None:
            raise ValueError("write_report: validation_counts needs the containment of the whole set")
        d.n_validation, d.n_failed = validation_counts
        n_valid = d.n_validation - d.n_failed
    drawn = min(n_loaded, max_drawn)
    val_txt = f"; blue: {drawn} of {n_valid} validation trajectories" if n_valid else ""
    if description is None:
        from sts_core.systems.sts import plugin as sts

        comps, claims_fn, system = _sts_components(), sts._claims, "sts"
    else:
        comps, claims_fn, system = description.components, description.claims, description.name
    paper = system == "sts"  # the paper's system: its figures, figure labels and timings
    if n_loaded < n_valid:
        notes.append(f"figures are drawn from {n_loaded} of the {n_valid} valid validation trajectories (every "
                     "trajectory leaving the bounds first, then evenly spaced); containment counts all of them.")
    if n_loaded > max_drawn:
        notes.append(f"time-series figures draw {max_drawn} of the {n_loaded} validation trajectories "
                     "(every trajectory leaving the bounds first, then evenly spaced)"
                     + (f"; the CoM clouds show all {n_loaded}." if paper else "."))
    if d.n_failed:
        notes.append(f"{d.n_failed} of {d.n_validation} validation samples failed to integrate; excluded from the "
                     "figures and counted in the containment.")
    if "falsified" in groups:
        notes.append("dashed dark green: bounds after falsification (group 'falsified').")


    def series(sym: str, name: str, what: str, file: str) -> None:
        title = f"{what} over-approximations $[\\underline{{r^{sym}}}(t), \\overline{{r^{sym}}}(t)]$, $t \\in T_s$"
        paths.append(_save(F.time_series_figure(d, sym, comps[sym], max_drawn=max_drawn, title=title + val_txt),
                           out_dir / file))

    req_rows = S.requirements_rows(requirements) if requirements is not None else []
    if any(r["verdict"] != "holds" for r in req_rows):
        paths.append(_save(F.requirements_figure(requirements, d, comps), out_dir / "requirements.png"))
    series("x", "states", "State", "states.png")
    series("y", "outputs", "Output", "outputs.png")
    if paper:
        for pair, file, what, equal in ((("xCoM", "yCoM"), "com_position.png", "CoM position", True),
                                        (("dxCoM", "dyCoM"), "com_velocity.png", "CoM velocity", False)):
            fig = F.com_boxes_figure(d, comps["y"], pair, equal=equal, title=f"{what}: over-approximation boxes at "
                                     "t = 0 (cyan), 1.75 (magenta), 3.5 s (green)")
            paths.append(_save(fig, out_dir / file))
    series("u", "inputs", "Input", "inputs.png")

    rounds = S.falsification_rounds(falsification, d.t)
    fals_summary = S.falsification_summary(falsification, rounds)
    if rounds:
        paths.append(_save(F.falsification_figure(rounds, paper=paper), out_dir / "falsification.png"))
    else:
        notes.append("falsification.png skipped: no falsification information given"
                     + (" (none of J_F / J_F_t found)" if falsification is not None else "") + ".")

    dz_meta: dict[str, Any] = {}
    if paper:  # the paper's zoom on the effect of d on the dyCoM bounds
        k = comps["y"].names.index("dyCoM")
        comp = S.compensation(groups, k)
        window = S.dzeta_window(d.t, comp, dzeta_window)
        switches = S.d_switches(d.t, comp, window, comps["p"].names) if comp is not None else None
        fig = F.dzeta_effect_figure(d, comps["y"], comps["p"], k, window=window, compensation=comp,
                                    switches=switches, max_drawn=max_drawn, paper=True)
        paths.append(_save(fig, out_dir / "dzeta_effect.png"))
        t0, t1 = fig.axes[0].get_xlim()
        dz_meta = {"window_s": [float(t0), float(t1)]}
        if comp is not None:
            sel = (d.t >= t0 - 1e-9) & (d.t <= t1 + 1e-9)
            dz_meta["switches"] = switches
            dz_meta["max_compensation_in_window_cm_s"] = float(100 * comp["correction"][sel].max())
    if convergence is not None:
        paths.append(_save(F.convergence_figure(convergence), out_dir / "convergence.png"))
    if sensitivity is not None:  # built and drawn on a worker, from the group, while the others are built here
        paths += sent if sent is not None else drawing.save_built(_SensitivityFigures(), (sensitivity, comps), out_dir)

    contain = dict(S.to_jsonable(containment)) if containment is not None else S.containment_section(groups, **tol)
    if claims is not None:
        rows = [dict(r) for r in claims]
    else:
        final = S.final_name(groups)
        if final == "bounds" or groups.get("validation") is None:
            final_c = {s: contain[s] for s in ("x", "y", "u") if s in contain}
        else:
            final_c = S.containment_of(groups["validation"], groups[final], **tol)
            final_c.pop("outside_samples")
        rows = S.claims_rows(claims_fn, groups, final_c, confirmed=None if trust is None else trust["confirmed"])
    summary = {
        "system": system,
        "verdict": verdict or [],
        "requirements": req_rows,
        "final_bounds": S.final_bounds_rows(d, comps),
        "claims": rows,
        "containment": contain,
        "timings": timings,
        "paper_timings_h": PAPER_TIMINGS_H if paper else None,
        "falsification": fals_summary,
        "dzeta_effect": dz_meta,
        "n_validation": d.n_validation,
        "n_validation_failed": d.n_failed,
        "n_validation_drawn": drawn,
        "figures": [p.name for p in paths],
        "notes": notes,
        "report_seconds": None,
    }
    if trust is not None:
        summary["trust"] = trust
    summary.update({"convergence": convergence, "guaranteed": guaranteed})
    if sensitivity is not None:
        from ..run.importance import summary as sensitivity_summary

        decided = [{"claim": f"requirement {r['name']!r} ({r['verdict']})", "symbol": r["symbol"],
                    "component": r["signal"].split(".")[-1], "t": r["time"]} for r in req_rows if r.get("symbol")]
        summary["sensitivity"] = sensitivity_summary(sensitivity, decided + rows)
    summary.update(extra or {})
    harder = harder() if callable(harder) else harder
    summary.update(harder or {})
    drawing.finish()
    summary["report_seconds"] = round(_time.perf_counter() - t_start, 3)
    summary = S.to_jsonable(summary)
    js = out_dir / "summary.json"
    write_file(js, json.dumps(summary, indent=2, allow_nan=False) + "\n")
    text, diagnostics, figures = _markdown(summary, paper)
    if sensitivity is not None:
        text += sensitivity_markdown(summary["sensitivity"], comps)
    diagnostics = ((trust_markdown(trust, convergence, guaranteed) if trust is not None else "") + "\n" + diagnostics
                   + (_harder_markdown(harder) if harder else ""))
    text += "\n" + DIAGNOSTICS + _demoted(diagnostics) + "\n" + figures
    md = out_dir / "summary.md"
    write_file(md, text)
    return paths + [js, md]


def readable_store(store_path: str | Path) -> Path:
    """The store's path, if a report can read it now: FileNotFoundError when there is no store, StoreError while
    a run writes it."""
    path = Path(store_path)
    if not (path / "zarr.json").exists():
        raise FileNotFoundError(f"{path}: no sts-reach store here")
    from storage.lock import RunLock
    from storage.store import StoreError

    holder = RunLock(path).live_holder()
    if holder is not None:
        raise StoreError(f"{path}: a run (host {holder.get('host')}, pid {holder.get('pid')}) is writing this store; "
                         "make the report when it has finished (`sts-reach status` shows how far it is)")
    return path


def run_report(store_path: str | Path, out_dir: Path, max_figure_samples: int = 2000,
               config: "RunConfig | None" = None, executor=None) -> list[Path]:
    """The report of a finished run's store (a store of designs: :func:`workflow.api.report_from_store`).
    Containment reads the validation and corner groups chunk by chunk; the figures load at most
    ``max_figure_samples`` validation trajectories (every one leaving the bounds first), so memory does
    not grow with the number of samples. ``config``: the store's configuration when already built (the
    run that made the store), else built from the store. ``executor``: draw the figures as its tasks."""
    path = readable_store(store_path)
    if store_attrs(path).get("kind"):  # a comparison's or a search's: the designs' report is above this one
        raise FileNotFoundError(f"{path}: a store of designs; its report is workflow.report_from_store's "
                                "(`sts-reach report`)")
    lazy = {g: ds for g in ("reference", "samples", "bounds", "validation", "corners", "convergence", "falsified",
                            "sensitivity", "guaranteed")
            if (ds := open_group(path, g)) is not None}
    if "bounds" not in lazy:
        raise FileNotFoundError(f"{path}: the analysis has not finished (no bounds group); run `sts-reach run`")
    if executor is not None:
        from ..run.tasks import warm_up_drawing

        executor.warm_up(warm_up_drawing, DPI)
    groups = {g: lazy[g].load() for g in ("reference", "bounds", "falsified") if g in lazy}
    bounds = groups["bounds"]
    final_name = S.final_name(groups)
    from ..config import RunConfig

    attrs = store_attrs(path)
    if config is None or config.hash != attrs["config_hash"]:
        config = RunConfig.from_dict(json.loads(attrs["config"]))
    description = config.description
    drawing, sent = _Drawing(executor), None
    if "sensitivity" in lazy:  # a worker reads the group and draws these while this process reads the rest
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        sent = drawing.save_built(_SensitivityFigures(), (str(path), description.components), Path(out_dir))
    tol = {"rtol": config["trust"]["rtol"], "atol": config["trust"]["atol"]}
    targets = {k: groups[k] for k in ("bounds", "falsified") if k in groups}
    contained = contained_final = None
    harder: dict = {}
    validation_counts = None
    corners = None
    if "corners" in lazy:  # the largest check (2^n_p corners), on a worker while this process goes on
        from ..run.tasks import group_containment

        args = (str(path), "corners", targets, tol["rtol"], tol["atol"])
        corners = executor.submit(group_containment, *args) if executor is not None else group_containment(*args)
    if "validation" in lazy:
        c = S.containment_of(lazy["validation"], targets, **tol)
        outside = c["bounds"].pop("outside_samples")
        if "falsified" in c:
            c["falsified"].pop("outside_samples")
            harder["validation_in_falsified"] = c["falsified"]
        contained, contained_final = c["bounds"], c[final_name]
        n = lazy["validation"].sizes["sample"]
        groups["validation"] = lazy["validation"].isel(sample=drawn_indices(n, outside, max_figure_samples)).load()
        validation_counts = (n, int((lazy["validation"]["status"] != 0).sum()))

    def harder_sections() -> dict:  # write_report calls it once the figures are drawing (the corners' task meanwhile)
        if corners is not None:
            c = executor.result(corners) if executor is not None else corners
            harder["corners_in_bounds"] = {k: v for k, v in c["bounds"].items() if k != "outside_samples"}
            if "falsified" in c:
                harder["corners_in_falsified"] = {k: v for k, v in c["falsified"].items() if k != "outside_samples"}
        return {k: harder[k] for k in ("corners_in_bounds", "corners_in_falsified", "validation_in_falsified")
                if k in harder}

    record = json.loads(groups["falsified"].attrs["record"]) if "falsified" in groups else None
    known = {name: int(lazy[g].sizes["sample"]) for g, name in (("samples", "P_b"), ("validation", "P_s"),
                                                                ("corners", "corners")) if g in lazy}
    holdout = json.loads(bounds.attrs["holdout"]) if "holdout" in bounds.attrs else None
    trust = S.trust_summary(record, known, holdout)
    if record is not None:
        trust["widening"] = S.widening(bounds, groups["falsified"])
    rows = S.claims_rows(description.claims, groups, contained_final, confirmed=trust["confirmed"])
    timings = {}  # every stage: the bounds' group holds those up to it, each later group its own
    for g in ("bounds", "convergence", "falsified", "sensitivity", "requirements", "guaranteed"):
        ds = lazy.get(g) if g != "requirements" else open_group(path, g)
        if ds is not None:
            timings.update(json.loads(ds.attrs.get("timings", "{}")))
    timings = timings or None
    conv = S.convergence_summary(lazy["convergence"].load()) if "convergence" in lazy else None
    sound = S.guaranteed_summary(lazy["guaranteed"].load()) if "guaranteed" in lazy else None
    from storage.store import Store

    st = Store(path, json.loads(attrs["config"]), attrs["config_hash"])
    extra = {"store": str(path), "config_hash": attrs["config_hash"],
             "repairs": {g: log for g in ("samples", "validation", "corners") if g in lazy and (log := st.repairs(g))},
             "vertices": json.loads(bounds.attrs.get("vertices", "{}")),
             "failed_samples": int(bounds.attrs.get("failed_samples", 0)), "claims_from": final_name}
    return write_report(groups, Path(out_dir), claims=rows, containment=contained, falsification=record,
                        timings=timings, validation_counts=validation_counts, verdict=S.verdict_lines(trust),
                        description=description, tolerance=tol, trust=trust, convergence=conv, guaranteed=sound,
                        harder=harder_sections, extra=extra,
                        sensitivity=lazy["sensitivity"].load() if "sensitivity" in lazy else None,
                        requirements=S.open_requirements(path), executor=executor, drawing=drawing, sent=sent)
