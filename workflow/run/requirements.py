"""The requirements phase: every requirement of the run (:mod:`sts_core.requirements`) answered from what the
run has, into the ``requirements`` group.

1. the bounds' margin ρ̲ on the final over-approximation (holds when ≥ 0 and no known trajectory leaves them);
2. the robustness of every trajectory the run simulated: P_b, P_s and the corners (tasks over the stored
   chunks), the vertices of the final Proposition 1 and the refinement's evidence points;
3. for a requirement that neither decides, the counterexample search (a task each; with the falsification
   enabled, as the refinement's searches) from the Proposition-1
   vertex where the bounds come nearest the limit and from the least robust known trajectory; the points it
   simulates are known trajectories too, checked against the final bounds (one outside contradicts them,
   and the group says so);
4. the holdout bound ε_req from the k of M validation trajectories violating it.

The group records which requirements it answers (``requirements_key``): a run with other requirements
recomputes it, and nothing else.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from sts_core.description import SYMBOLS
from sts_core.overapprox import distinct_vertices, vertex_parameters
from sts_core.refinement import holdout_bound
from sts_core.requirements import Requirement, bounds_margin, robustness, tolerance, verdict
from sts_core.validation import witnesses
from storage.store import Store, make_dataset, open_group

from ..config import RunConfig
from .tasks import chunk_values, reference_values, requirement_chunk, requirement_search, trajectory_values

GROUP = "requirements"


@dataclass
class _Nearest:
    """The least robust trajectory of one requirement so far: ρ, its source and where to find its values."""

    rho: float = np.inf
    source: str = ""
    p: np.ndarray | None = None
    V: np.ndarray | None = None
    t: int = 0
    v: float = 0.0
    locate: tuple | None = None  # (group, sample) of a stored trajectory, read once at the end

    def offer(self, rho: float, source: str, p=None, V=None, t: int = 0, v: float = 0.0, locate=None) -> None:
        if np.isfinite(rho) and rho < self.rho:
            self.rho, self.source, self.p, self.V, self.t, self.v, self.locate = rho, source, p, V, t, v, locate


def stacked_final(config: RunConfig, store: Store) -> dict[str, np.ndarray]:
    """The final bounds of the store, stacked along [x, y, u]: lower, upper (T, n_v), S_lower, S_upper (T, n_v, n_p)."""
    final = open_group(store.path, store.final_group())
    dims = dict(SYMBOLS)
    cat = lambda fmt, *rest: np.concatenate(  # noqa: E731
        [final[fmt.format(s)].transpose("time", dims[s], *rest).values for s, _ in SYMBOLS], axis=1)
    return {"lower": cat("{}_lower"), "upper": cat("{}_upper"), "S_lower": cat("S_{}_lower", "param"),
            "S_upper": cat("S_{}_upper", "param")}


def bounds_state(store: Store) -> str:
    """The final bounds as the refinement left them (:data:`sts_core.requirements.BOUNDS`): "confirmed" (no known
    trajectory outside), "contradicted" (its budget ran out with some outside) or "unchecked" (it did not run)."""
    if not store.has_group("falsified"):
        return "unchecked"
    converged = json.loads(store.group_attrs("falsified")["record"])["converged"]
    return "confirmed" if converged else "contradicted"


def requirements_phase(config: RunConfig, store: Store, executor, record, log, evaluate=None,
                       evidence: np.ndarray | None = None) -> None:
    """Answer every requirement of ``config`` (see the module docstring) and write the ``requirements`` group.
    ``evaluate``: the run's vertex evaluator (values at Proposition 1's vertices, read or simulated);
    ``evidence``: the refinement's evidence values (k, T, n_v) when it ran in this process (else simulated
    again from the stored ``p_evidence``)."""
    start = time.perf_counter()
    reqs = config.requirements
    d = config.description
    t, ref = d.t_eval, reference_values(config)
    tr = config["trust"]
    rtol, atol = tr["rtol"], tr["atol"]
    cfg_json = config.to_json()
    final = stacked_final(config, store)
    state = bounds_state(store)
    nearest = [_Nearest() for _ in reqs]
    margins = [bounds_margin(r, final["lower"], final["upper"], ref, t) for r in reqs]

    # the stored trajectories, chunk by chunk on the cluster
    groups = [g for g in ("samples", "validation", "corners") if store.has_group(g)]
    tasks = [(str(store.path), cfg_json, g, c) for g in groups for c in range(store.group_attrs(g)["n_chunks"])]
    results = executor.map(requirement_chunk, tasks, label="requirements: known trajectories")
    k_validation = np.zeros(len(reqs), dtype=np.int64)
    M = 0
    for (_, _, g, _), res in zip(tasks, results):
        for i, req in enumerate(reqs):
            rho = res["rho"][i]
            if g == "validation":
                tol = np.array([tolerance(req, v, rtol, atol) for v in res["v"][i]])
                k_validation[i] += int(np.sum(~np.isfinite(rho) | (rho < -tol)))
            if np.isfinite(rho).any():
                j = int(np.nanargmin(rho))
                nearest[i].offer(float(rho[j]), g, t=int(res["t"][i, j]), v=float(res["v"][i, j]),
                                 locate=(g, res["start"] + j))
        if g == "validation":
            M += res["rho"].shape[1]

    # the vertices of the final Proposition 1 (corners, when the corners were simulated) and the evidence
    pi_lower, pi_upper, _ = vertex_parameters(final["S_lower"], final["S_upper"], d.box.lower, d.box.upper)
    extra: list[tuple[str, np.ndarray, np.ndarray]] = []
    if "corners" not in groups:
        vertices = distinct_vertices(pi_lower, pi_upper)[0]
        V = evaluate(vertices) if evaluate is not None else np.concatenate(executor.map(
            trajectory_values, [(cfg_json, vertices[k:k + 256]) for k in range(0, len(vertices), 256)],
            label="requirements: vertices"))
        extra.append(("vertices", vertices, V))
    if store.has_group("falsified"):
        P_ev = open_group(store.path, "falsified")["p_evidence"].values
        if len(P_ev):
            if evidence is None or len(evidence) != len(P_ev):
                chunk = int(config["sampling"]["chunk_size"])
                evidence = np.concatenate(executor.map(trajectory_values, [(cfg_json, P_ev[k:k + chunk]) for k in
                                                                           range(0, len(P_ev), chunk)],
                                                       label="requirements: evidence"))
            extra.append(("evidence", P_ev, evidence))
    for source, P, V in extra:
        for i, req in enumerate(reqs):
            r = robustness(req, V, ref, t)
            if np.isfinite(r.rho).any():
                j = int(np.nanargmin(r.rho))
                nearest[i].offer(float(r.rho[j]), source, P[j], V[j], int(r.t[j]), float(r.v[j]))

    # the searches, for the requirements that neither the bounds nor a known trajectory decides
    def decided(i: int) -> bool:
        n, req = nearest[i], reqs[i]
        violated = np.isfinite(n.rho) and n.rho < -tolerance(req, n.v, rtol, atol)
        return violated or (margins[i][0] >= 0 and state != "contradicted")

    searching = config["falsification"]["enabled"]  # the counterexample search is a falsification
    searched = [i for i, req in enumerate(reqs) if searching and not decided(i) and req.budget > 0]
    starts = {}
    for i in searched:
        req, (_, k, side) = reqs[i], margins[i]
        vertex = (pi_upper if side > 0 else pi_lower)[k, req.index]
        rows = [vertex]
        n = nearest[i]
        if n.locate is not None or n.p is not None:
            p = n.p if n.p is not None else store.read_rows(n.locate[0], "p", np.array([n.locate[1]]))[0]
            if not np.array_equal(p, vertex):
                rows.append(p)
        starts[i] = np.array(rows)
    found = executor.map(requirement_search, [(cfg_json, reqs[i].name, starts[i]) for i in searched],
                         label="requirements: counterexample searches")
    contradicted = []
    simulations = np.zeros(len(reqs), dtype=np.int64)
    for i, res in zip(searched, found):
        simulations[i] = res.n_simulations
        if res.p is not None:
            nearest[i].offer(res.rho, "search", res.p, res.V, res.t, float(res.V[res.t, reqs[i].index]))
        w = witnesses(res.V_all, final["lower"], final["upper"], rtol=rtol, atol=atol)
        for k in range(len(w)):
            contradicted.append({"requirement": reqs[i].name, "p": res.P[w.index[k]].tolist(),
                                 "t": float(t[w.t[k]]), "component": d.stacked_names[int(w.component[k])],
                                 "excess": float(w.excess[k])})
    if contradicted:
        state = "contradicted"
        log(f"requirements: {len(contradicted)} trajectory(ies) of the counterexample searches leave the final "
            "bounds: the bounds are NOT confirmed")

    ds = requirements_dataset(config, store, reqs, margins, nearest, state, k_validation, M, simulations, rtol, atol)
    attrs = {"requirements": json.dumps([r.to_dict() for r in reqs]), "requirements_key": config.requirements_key,
             "run_key": config.run_key,
             "bounds": store.final_group(), "bounds_state": state, "contradicted": json.dumps(contradicted),
             "M": M, "beta": tr["beta"], "searched": json.dumps([reqs[i].name for i in searched]),
             **record.phase("requirements", start)}
    store.write_group(GROUP, ds, attrs=attrs)
    counts = {v: int(np.sum(ds["verdict"].values == v)) for v in ("holds", "violated", "undecided")}
    log("requirements: " + ", ".join(f"{n} {v}" for v, n in counts.items())
        + (f" ({int(simulations.sum())} search simulations)" if len(searched) else ""))


def requirements_dataset(config: RunConfig, store: Store, reqs: tuple[Requirement, ...], margins, nearest,
                         state: str, k_validation: np.ndarray, M: int, simulations: np.ndarray, rtol: float,
                         atol: float):
    """The ``requirements`` group's dataset from what the phase found."""
    d = config.description
    t, ref = d.t_eval, reference_values(config)
    n_req, n_p, T, n_v = len(reqs), len(d.parameters), len(t), len(d.stacked_names)
    data: dict[str, Any] = {k: np.full(n_req, np.nan) for k in ("margin_lower", "margin_upper", "time", "epsilon",
                                                                "counterexample_value")}
    for k in ("verdict", "reason", "text", "signal", "unit", "nearest_source"):
        data[k] = np.empty(n_req, dtype=object)
    data["k_validation"], data["simulations"] = k_validation, simulations
    P, V = np.full((n_req, n_p), np.nan), np.full((n_req, T, n_v), np.nan)
    violated = np.zeros(n_req, dtype=bool)
    for i, (req, (m_lo, k_lo, _), n) in enumerate(zip(reqs, margins, nearest)):
        if n.locate is not None:  # a stored trajectory: read its values once
            g, j = n.locate
            n.p = store.read_rows(g, "p", np.array([j]))[0]
            chunk = j // int(store.group_attrs(g)["chunk_size"])
            n.V = chunk_values(config, store, g, chunk)[2][j - store.chunk_slice(g, chunk).start]
        m_up = n.rho if np.isfinite(n.rho) else np.nan
        v, why = verdict(m_lo, m_up, tolerance(req, n.v, rtol, atol) if np.isfinite(n.rho) else 0.0, state)
        violated[i] = v == "violated"
        data["verdict"][i], data["reason"][i] = v, why
        data["text"][i], data["signal"][i], data["unit"][i] = req.text, req.signal, req.unit
        data["margin_lower"][i], data["margin_upper"][i] = m_lo, m_up
        data["time"][i] = t[n.t] if violated[i] else t[k_lo]
        data["nearest_source"][i] = n.source
        if n.p is not None:
            P[i], V[i] = n.p, n.V
            s = n.V[n.t, req.index] - (ref[n.t, req.index] if req.relative else 0.0)
            if violated[i]:
                data["counterexample_value"][i] = s * req.scale
        data["epsilon"][i] = holdout_bound(int(k_validation[i]), M, config["trust"]["beta"]) if M else np.nan
    data["nearest_p"], data["counterexample_p"] = P, np.where(violated[:, None], P, np.nan)
    for sym, _ in SYMBOLS:
        sl = d.slices[sym]
        data[f"nearest_{sym}"] = V[:, :, sl]
        data[f"counterexample_{sym}"] = np.where(violated[:, None, None], V[:, :, sl], np.nan)
    ds = make_dataset(config.schema, GROUP, data, t)
    return ds.assign_coords(requirement=np.array([r.name for r in reqs], dtype=object))


def requirements_current(config: RunConfig, store: Store) -> bool:
    """Whether the store's ``requirements`` group answers this configuration's requirements."""
    if not store.has_group(GROUP):
        return False
    return store.group_attrs(GROUP).get("requirements_key") == config.requirements_key
