"""The dataset's schema: groups, dimensions, coordinates, units and long names, all
derived from the problem description (:class:`sts_core.description.ProblemDescription`).

A public interface: users open each group with ``xarray.open_zarr(path, group=...)``. Each sample
group's completion record (per chunk) lives in its subgroup ``<group>/completion``, out of the way
of a user opening the group, where resume finds it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sts_core.description import SYMBOLS, ProblemDescription
from sts_core.global_sensitivity import CROSS_MOMENTS, VALUE_MOMENTS, set_sizes
from sts_core.sensitivity import Status

SCHEMA_VERSION = 6  # 2: chunk file sizes; 3: P_s i.i.d. uniform, refinement; 4: any system, completion subgroup;
                    # 5: the sampled bounds of each chunk of P_b, written with it; 6: each chunk's moments, the
                    # sensitivity group (and, added beside the others, the requirements group)

GROUPS = ("reference", "samples", "validation", "corners", "bounds", "convergence", "falsified", "sensitivity",
          "requirements", "guaranteed")

SAMPLE_GROUPS = ("samples", "validation", "corners")
COMPLETION = "completion"  # subgroup of each sample group holding its completion record

CHUNK_NBYTES = ("size of each array's file for the chunk, recorded with the completion record "
                "(-1: not recorded; 0: no file, the chunk held only the fill value)")

Spec = tuple[tuple[str, ...], str, str]  # (dims, units, long_name)


def _per_component(units: tuple[str, ...]) -> str:
    return "per component: " + ", ".join(units)


@dataclass(frozen=True, eq=False)
class Schema:
    """Every group's variables, name → (dims, units, long_name), and the coordinates, of one problem."""

    description: ProblemDescription
    variables: dict[str, dict[str, Spec]] = field(init=False)
    coord_values: dict[str, tuple[str, ...]] = field(init=False)
    coords: dict[str, tuple[str | None, str]] = field(init=False)

    def __post_init__(self) -> None:
        d = self.description
        comp = {"state": d.states, "output": d.outputs, "input": d.inputs, "param": d.parameters}
        units = {dim: _per_component(c.units) for dim, c in comp.items()}
        coords = {"time": ("s", "time"),
                  "chunk_array": (None, "chunked array of the group whose chunk file size chunk_nbytes records"),
                  "n_samples": ("1", "number of samples of P_b (its first n) from which the sampled bounds are taken"),
                  "evidence": (None, "parameter vector whose sensitivities the refinement computed"),
                  "moment": (None, "sum over the chunk's successful samples of v - v_hat: min, max, sum, sum of squares"),
                  "cross_moment": (None, "sum over the chunk's successful samples: (v - v_hat)(p - p_hat), S^2"),
                  "mode": ("1", "eigenvector of the active-subspace matrix C, by decreasing eigenvalue"),
                  "set_size": ("1", "number of parameters in a set whose collinearity is examined")}
        for dim, c in comp.items():
            coords[dim] = (None, f"{dim} component: " + ", ".join(f"{n} ({ln})" for n, ln in zip(c.names, c.long_names)))
        coords["param2"] = (None, "parameter, the second of a pair: " + ", ".join(d.parameters.names))
        per_p = {dim: f"{dim} units per parameter units" for dim in ("state", "output", "input")}
        v: dict[str, dict[str, Spec]] = {}
        v["reference"] = {
            "x_hat": (("time", "state"), units["state"], "reference state x_hat(t)"),
            "u_hat": (("time", "input"), units["input"], "reference input u_hat(t)"),
            "y_hat": (("time", "output"), units["output"], "reference output y_hat(t)"),
            "p_hat": (("param",), units["param"], "nominal parameters p_hat"),
            "p_lower": (("param",), units["param"], "lower corner of the parameter box"),
            "p_upper": (("param",), units["param"], "upper corner of the parameter box"),
            **{k: (dims, u, ln) for k, (dims, _, u, ln) in d.extra_reference.items()},
        }
        status = (("sample",), "1", "integration status: " + ", ".join(f"{int(v)} {v.name.lower().replace('_', ' ')}"
                                                                       for v in Status))
        simulated = {
            "x": (("sample", "time", "state"), units["state"], "closed-loop state Phi^x(t; p) (eq:system generic)"),
            "y": (("sample", "time", "output"), units["output"], "output zeta(x, p) (eq:static system y)"),
            "u": (("sample", "time", "input"), units["input"], "input K(t, x, p) (eq:static system u)"),
            "status": status,
        }
        v["samples"] = {
            "p": (("sample", "param"), units["param"], "parameter samples P_b (Latin hypercube)"),
            "x": simulated["x"],
            "S_x": (("sample", "time", "state", "param"), per_p["state"], "state sensitivity S^x(t; p) (eq:sensitivity system)"),
            "status": status,
            **{f"S_{sym}_chunk_{side}": (("chunk", "time", dim, "param"), per_p[dim],
                                         f"sampled {side} bound of S^{sym} over the chunk's successful samples "
                                         "(eq:SamplingApproach; NaN where none succeeded)")
               for sym, dim in SYMBOLS for side in ("lower", "upper")},
            **{k: spec for sym, dim in SYMBOLS for k, spec in _chunk_moments(sym, dim, units[dim], per_p[dim]).items()},
        }
        v["validation"] = {"p": (("sample", "param"), units["param"],
                                 "validation parameters P_s (i.i.d. uniform over the box: the holdout set)"), **simulated}
        v["corners"] = {"p": (("sample", "param"), units["param"], "the corners of the parameter box"), **simulated}
        v[COMPLETION] = {
            "chunk_complete": (("chunk",), "1", "1 once the chunk's data is written (written after the data)"),
            "chunk_nbytes": (("chunk", "chunk_array"), "byte", CHUNK_NBYTES),
        }
        bounds: dict[str, Spec] = {}
        for sym, dim in SYMBOLS:
            for side in ("lower", "upper"):
                bounds[f"S_{sym}_{side}"] = (("time", dim, "param"), per_p[dim],
                                             f"sampled {side} bound of S^{sym} (eq:SamplingApproach)")
                bounds[f"{sym}_{side}"] = (("time", dim), units[dim], f"{side} over-approximation r^{sym} (Proposition 1)")
            bounds[f"{sym}_tight"] = (("time",), "1", f"1 where all compensations d are 0 for {sym} (Proposition 1: tight)")
        v["bounds"] = bounds
        v["falsified"] = {
            **bounds,
            "p_evidence": (("evidence", "param"), units["param"],
                           "parameters whose sensitivities the refinement added (witness segments and search points)"),
            "evidence_round": (("evidence",), "1", "refinement round that added the parameter vector"),
            **{f"{sym}_held_out_{side}": (("time", dim), units[dim],
                                          f"{side} over-approximation r^{sym} that the holdout set judged (when it fed "
                                          "the refinement; the final bounds are its hull with the refined ones)")
               for sym, dim in SYMBOLS for side in ("lower", "upper")},
        }
        v["convergence"] = {
            **{f"{sym}_{side}": (("n_samples", "time", dim), units[dim],
                                 f"{side} over-approximation r^{sym} (Proposition 1) from the first n_samples of P_b")
               for sym, dim in SYMBOLS for side in ("lower", "upper")},
            **{f"corners_leaving_{sym}": (("n_samples",), "1", f"box corners leaving the {sym} over-approximation somewhere")
               for sym in ("x", "y", "u", "any")},
        }
        v["guaranteed"] = {
            "S_x_lower": (("time", "state", "param"), per_p["state"],
                          "sound lower bound of S^x over the whole box (validated interval integration; -inf where not verified)"),
            "S_x_upper": (("time", "state", "param"), per_p["state"],
                          "sound upper bound of S^x over the whole box (validated interval integration; +inf where not verified)"),
            "x_lower": (("time", "state"), units["state"], "sound lower bound of x over the whole box"),
            "x_upper": (("time", "state"), units["state"], "sound upper bound of x over the whole box"),
            "width_ratio": (("time",), "1", "median over entries of the sound S^x width over the sampled S^x width"),
        }
        v["sensitivity"] = {k: spec for sym, dim in SYMBOLS for k, spec in
                            _sensitivity(sym, dim, units[dim], per_p[dim]).items()}
        v["requirements"] = _requirements(units)
        coords["requirement"] = (None, "requirement (its name): a bound on a signal, always, at a time or eventually")
        coords["t"] = ("s", "output time T_s of the stored trajectories")
        per_metric = "per metric: the units of its components (rad, m, N, ...)"
        for name, what in (("comparison", "final over-approximation r^{sym} (Proposition 1, refined) of each design"),
                           ("hull", "hull of the sampled trajectories (P_b and P_s, Monte Carlo) of each design")):
            v[name] = {f"{sym}_{side}": (("controller", "time", dim), units[dim], f"{side} " + what.format(sym=sym))
                       for sym, dim in SYMBOLS for side in ("lower", "upper")}
        v["comparison"].update({f"{sym}_hat": (("controller", "time", dim), units[dim], f"reference {sym}_hat(t) of each design")
                                for sym, dim in SYMBOLS})
        v["comparison"]["status"] = (("controller",), "1", "0 analysed, 1 failed (see reason)")
        v["comparison"]["reason"] = (("controller",), "", "why the design failed (empty when analysed)")
        v["comparison"]["design_key"] = (("controller",), "", "the design's group under designs/ (its configuration hash)")
        v["ranking"] = {
            "oa_metric": (("controller", "metric"), per_metric, "worst-case deviation from the reference, from the over-approximation"),
            "mc_metric": (("controller", "metric"), per_metric, "worst-case deviation from the reference, from the Monte Carlo hull"),
            "oa_normalised": (("controller", "metric"), "1", "oa_metric over the normaliser's (compare.normalise)"),
            "mc_normalised": (("controller", "metric"), "1", "mc_metric over the normaliser's (compare.normalise)"),
            "score": (("controller",), "1", "combined normalised metrics of the over-approximation (lower: more robust)"),
            "mc_score": (("controller",), "1", "combined normalised metrics of the Monte Carlo hull"),
            "rank": (("controller",), "1", "rank by score (1: most robust; 0: failed, unranked)"),
            "mc_rank": (("controller",), "1", "rank by mc_score (1: most robust; 0: failed, unranked)"),
            "group_score": (("controller", "metric_group"), "1", "combined normalised metrics of each metric group"),
            "pareto": (("controller",), "1", "1 on the Pareto front of the first two metric groups' scores"),
            "status": v["comparison"]["status"],
            "reason": v["comparison"]["reason"],
            "confirmed": (("controller",), "1", "1: no known trajectory leaves the design's final bounds; 0: some do "
                                                  "(the refinement budget ran out); -1: not checked (no refinement)"),
            "epsilon": (("controller",), "1", "holdout bound: P(a new trajectory leaves) <= epsilon at confidence 1 - beta"),
            "score_at_n": (("n_samples", "controller"), "1",
                           "score from the over-approximation of the first n_samples of P_b (before refinement)"),
            "rank_correlation_at_n": (("n_samples",), "1",
                                      "Spearman rho of score_at_n with the score from all of P_b (before refinement)"),
            "requirement_verdict": (("controller", "requirement"), "",
                                    "the design's verdict on the requirement: holds, violated, undecided ('' where it "
                                    "was not answered)"),
            "requirement_margin_lower": (("controller", "requirement"), "per requirement: the unit of its limits",
                                         "least robustness of any trajectory inside the design's final bounds"),
            "requirement_margin_upper": (("controller", "requirement"), "per requirement: the unit of its limits",
                                         "least robustness among the design's simulated trajectories (< 0: violated)"),
            "counterexample_p": (("controller", "requirement", "param"), units["param"],
                                 "parameters of the design's counterexample to the requirement (NaN where none)"),
        }
        coords["controller"] = (None, "design of the pool (compare)")
        coords["metric"] = (None, "ranking metric (compare)")
        coords["metric_group"] = (None, "group of ranking metrics (compare)")
        object.__setattr__(self, "variables", v)
        object.__setattr__(self, "coord_values", {**{dim: c.names for dim, c in comp.items()},
                                                  "param2": d.parameters.names, "moment": tuple(VALUE_MOMENTS),
                                                  "cross_moment": tuple(CROSS_MOMENTS),
                                                  "mode": tuple(range(len(d.parameters))),
                                                  "set_size": set_sizes(len(d.parameters))})
        object.__setattr__(self, "coords", coords)

    @property
    def sizes(self) -> dict[str, int]:
        """The length of every dimension but ``sample``, ``chunk`` and those of a comparison."""
        return {**self.description.sizes, **{dim: len(v) for dim, v in self.coord_values.items()}}


def _requirements(units: dict[str, str]) -> dict[str, Spec]:
    """The ``requirements`` group (sts_core.requirements): a verdict per requirement, its margins, where it is
    decided, its counterexample (when violated) and the simulated trajectory nearest to violating it."""
    own = "per requirement: the unit of its limits (see unit)"
    out: dict[str, Spec] = {
        "verdict": (("requirement",), "", "holds (the final bounds satisfy it), violated (a simulated trajectory "
                                          "does not) or undecided"),
        "reason": (("requirement",), "", "why the verdict, in words"),
        "text": (("requirement",), "", "the requirement in one line, in its own unit"),
        "signal": (("requirement",), "", "the state, output or input it bounds"),
        "unit": (("requirement",), "", "the unit of its limits and margins"),
        "margin_lower": (("requirement",), own, "least robustness of any trajectory inside the final bounds (STL "
                                                "robustness: positive satisfies); >= 0: holds"),
        "margin_upper": (("requirement",), own, "least robustness among the simulated trajectories; < 0: violated "
                                                "(the counterexample's excess)"),
        "time": (("requirement",), "s", "time at which the verdict is decided: the counterexample's worst time "
                                        "(violated), where the bounds come nearest the limit (otherwise)"),
        "k_validation": (("requirement",), "1", "validation trajectories (P_s) violating it (a failed integration "
                                                "counts as violating)"),
        "epsilon": (("requirement",), "1", "holdout bound: P(a new trajectory violates it) <= epsilon at confidence "
                                           "1 - beta (Bin^-1(k, M, beta))"),
        "simulations": (("requirement",), "1", "simulations of its counterexample search (0: none was needed)"),
        "counterexample_p": (("requirement", "param"), units["param"],
                             "parameters of the counterexample (NaN where the requirement is not violated)"),
        "counterexample_value": (("requirement",), own,
                                 "the signal of the counterexample at time, as the requirement reads it"),
        "nearest_p": (("requirement", "param"), units["param"],
                      "parameters of the simulated trajectory of least robustness (the counterexample when violated)"),
        "nearest_source": (("requirement",), "", "where that trajectory comes from: samples (P_b), validation (P_s), "
                                                 "corners, vertices (Proposition 1), evidence (the refinement), search"),
    }
    for sym, dim in SYMBOLS:
        out[f"counterexample_{sym}"] = (("requirement", "t", dim), units[dim],
                                        f"{dim} trajectory of the counterexample (NaN where there is none)")
        out[f"nearest_{sym}"] = (("requirement", "t", dim), units[dim], f"{dim} trajectory of least robustness")
    return out


def _chunk_moments(sym: str, dim: str, units: str, per_p: str) -> dict[str, Spec]:
    """The per-chunk sums of P_b's ``sym`` from which the ``sensitivity`` group is reduced."""
    return {
        f"{sym}_chunk_moments": (("chunk", "moment", "time", dim), units,
                                 f"min, max, sum and sum of squares of {sym} - {sym}_hat over the chunk's successful "
                                 "samples (units squared for the sum of squares)"),
        f"S_{sym}_chunk_moments": (("chunk", "cross_moment", "time", dim, "param"), per_p,
                                   f"sums over the chunk's successful samples of ({sym} - {sym}_hat)(p - p_hat) and "
                                   f"of (S^{sym})^2 (their own units: the product's, and the square's)"),
        f"S_{sym}_chunk_gram": (("chunk", dim, "param", "param2"), f"({per_p}) squared",
                                f"sum over the chunk's successful samples and the times of S^{sym}_ij S^{sym}_ik"),
    }


def _sensitivity(sym: str, dim: str, units: str, per_p: str) -> dict[str, Spec]:
    """The ``sensitivity`` group's variables of ``sym`` (sts_core.global_sensitivity)."""
    over = "over the successful samples of P_b"
    return {
        f"dgsm_{sym}": (("time", dim, "param"), f"({per_p}) squared",
                        f"DGSM nu_ij(t) = mean {over} of (d{sym}_i/dp_j)^2 (Sobol & Kucherenko 2009)"),
        f"total_upper_{sym}": (("time", dim, "param"), "1",
                               f"DGSM bound on the total Sobol index of p_j in {sym}_i(t): (b_j - a_j)^2 nu_ij / "
                               f"(pi^2 Var {sym}_i(t)), Var the population variance {over}; NaN where Var = 0"),
        f"first_lower_{sym}": (("time", dim, "param"), "1",
                               f"squared correlation of {sym}_i(t) and p_j {over}: a lower bound of the first-order "
                               "Sobol index; NaN where either does not vary"),
        f"width_share_{sym}": (("time", dim, "param"), "1",
                               f"share of p_j in the width bound of r^{sym}_i(t): (b_j - a_j)(max(|S_lower_ij|, "
                               "|S_upper_ij|) + 2|d_ij|) over its sum over the parameters, from the final sensitivity "
                               "bounds (the refined ones when the refinement ran) and d of eq:param bounds for OA"),
        f"width_bound_{sym}": (("time", dim), units,
                               f"sum over the parameters of (b_j - a_j)(max(|S_lower_ij|, |S_upper_ij|) + 2|d_ij|): "
                               f"a bound of the width of r^{sym}_i(t) (Proposition 1) wherever the sensitivity "
                               "bounds hold"),
        f"variance_{sym}": (("time", dim), f"({units}) squared", f"variance of {sym}_i(t) {over} (population)"),
        f"active_matrix_{sym}": (("param", "param2"), "1",
                                 f"C = mean {over} and times of S~^T S~, S~ = diag(1/sigma) S^{sym} diag(b - a), "
                                 "sigma_i the root mean over time of the variance of the component (sqrt(C_jj): the "
                                 "importance of p_j, Brun et al. 2001)"),
        f"eigenvalues_{sym}": (("mode",), "1", f"eigenvalues of C of {sym} (the active subspace), largest first"),
        f"eigenvectors_{sym}": (("param", "mode"), "1", f"eigenvectors of C of {sym}, columns by mode"),
        f"collinearity_{sym}": (("param", "param2"), "1",
                                f"collinearity index of the pair over the whole motion of {sym}: 1/sqrt(1 - |r|), r "
                                "the cosine of their columns of S~ (Brun et al. 2001); inf where one has no effect"),
        f"collinearity_by_size_{sym}": (("set_size",), "1",
                                        f"largest collinearity index over the sets of set_size parameters, over the "
                                        f"whole motion of {sym} (1/sqrt of the least eigenvalue of the set's block of "
                                        "the column-normalised C)"),
    }
