"""The accuracy check of ``sts-reach bench``: the pipeline's over-approximations (compiled kernels and
step, the configured tolerances, the description's stacking, :func:`sts_core.overapprox.over_approximate`)
against an independent path on the same parameter samples, which shares none of that code:

- the trajectories and sensitivities from SciPy's ``solve_ivp`` (its own DOP853, rtol 1e-12) on the
  model's NumPy closed forms (:mod:`sts_core.systems.sts.closed_forms`, not the numba kernels), all
  samples as one ODE;
- S^y and S^u by complex-step differentiation of ζ and of the feedback law along S^x (exact to
  round-off; no Jacobian of ζ or of K is used);
- the sampled bounds as plain minima and maxima, and Proposition 1 written out directly from
  `eq:param bounds for OA` (its own vertex bookkeeping and simulations).

Target (issue 13): within 1e-6 of the bounds' width. STS system only.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.integrate import solve_ivp

from sts_core import latin_hypercube
from sts_core.bounds import sampled_bounds
from sts_core.overapprox import over_approximate
from sts_core.systems.sts.closed_loop import STSClosedLoop
from sts_core.systems.sts.dynamics import _columns
from sts_core.systems.sts.closed_forms import compiled_com_values

from .config import RunConfig
from .run.pipeline import systems
from .run.tasks import simulate

STEP = 1e-30  # complex step: no subtractive cancellation, so any tiny step is exact to round-off


def fast_over_approximation(config: RunConfig, P: np.ndarray) -> dict[str, np.ndarray]:
    """The pipeline's path: batched integration, the description's stacking, sampled bounds
    (`eq:SamplingApproach`) and Proposition 1 for [x; y; u]: {"S_lower", "S_upper", "lower", "upper"}."""
    d = config.description
    sol = simulate(config, P, True)
    S = d.stacked_sensitivities(sol.x, sol.S_x, P)
    S_lower, S_upper = (np.asarray(b) for b in sampled_bounds(S, 0))

    def evaluate(vertices: np.ndarray) -> np.ndarray:
        return d.values(simulate(config, vertices, False).x, vertices)

    oa = over_approximate(S_lower, S_upper, d.box.lower, d.box.upper, evaluate)
    return {"S_lower": S_lower, "S_upper": S_upper, "lower": oa.lower, "upper": oa.upper, "vertices": oa.n_vertices}


def solve_ivp_trajectories(loop: STSClosedLoop, P: np.ndarray, t: np.ndarray, sensitivities: bool, rtol: float,
                           atol: float) -> tuple[np.ndarray, np.ndarray | None]:
    """x (n, T, 6) and S^x (n, T, 6, 12) of every row of P from one ``solve_ivp`` (DOP853) of all samples,
    with the NumPy right-hand side f(x, p, u) and its Jacobians (`eq:sensitivity system`)."""
    n, n_x, n_p = len(P), loop.n_x, loop.n_p
    width = n_x * (1 + n_p) if sensitivities else n_x

    def rhs(tau: float, y: np.ndarray) -> np.ndarray:
        Y = y.reshape(n, width)
        sched = tuple(s[0] for s in loop.exact_schedule(np.array([tau])))
        if not sensitivities:
            return loop.rhs_reference(sched, Y, P).ravel()
        value, jx, jp = loop.rhs_and_jacobians(sched, Y[:, :n_x], P)
        S = Y[:, n_x:].reshape(n, n_x, n_p)
        return np.concatenate([value, (jx @ S + jp).reshape(n, -1)], axis=1).ravel()

    y0 = np.zeros((n, width))
    y0[:, :n_x] = loop.x0
    sol = solve_ivp(rhs, (t[0], t[-1]), y0.ravel(), method="DOP853", t_eval=t, rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f"solve_ivp: {sol.message}")
    Y = sol.y.reshape(n, width, len(t)).transpose(0, 2, 1)
    return Y[..., :n_x], (Y[..., n_x:].reshape(n, len(t), n_x, n_p) if sensitivities else None)


def _zeta_complex(x: np.ndarray, p: np.ndarray) -> np.ndarray:
    """ζ(x, p) of complex arguments, (..., 4), from the NumPy closed form (no Jacobian of ζ)."""
    return compiled_com_values()(*_columns(x, p))["zeta"]


def complex_step_values(loop: STSClosedLoop, t: np.ndarray, x: np.ndarray, S: np.ndarray | None, P: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray | None]:
    """[x, y, u] (n, T, 14) and, with S^x, [S^x; S^y; S^u] (n, T, 14, 12), S^y and S^u as
    Im(g(x + i h S^x_j, p + i h e_j)) / h for g = ζ and g = the feedback law."""
    sched = loop.exact_schedule(t)
    p = P[:, None, :]
    values = np.concatenate([x, _zeta_complex(x.astype(complex), p.astype(complex)).real,
                             loop.feedback(sched, x)], axis=-1)
    if S is None:
        return values, None
    cols = []
    for j in range(P.shape[1]):
        xj = x + 1j * STEP * S[..., j]
        pj = p.astype(complex)
        pj[..., j] += 1j * STEP
        Sy = _zeta_complex(xj, pj).imag / STEP
        Su = loop.feedback(sched, xj).imag / STEP
        cols.append(np.concatenate([S[..., j], Sy, Su], axis=-1))
    return values, np.stack(cols, axis=-1)


def reference_over_approximation(config: RunConfig, P: np.ndarray, rtol: float = 1e-12, atol: float = 1e-14
                                 ) -> dict[str, np.ndarray]:
    """The independent path of the module docstring: {"S_lower", "S_upper", "lower", "upper", "vertices"}."""
    pr = config.problem
    loop, t, lo, up = pr.closed_loop, pr.t_eval, pr.box.lower, pr.box.upper
    x, S_x = solve_ivp_trajectories(loop, P, t, True, rtol, atol)
    _, S = complex_step_values(loop, t, x, S_x, P)
    S_lower, S_upper = S.min(axis=0), S.max(axis=0)
    # eq:param bounds for OA, then Proposition 1, entry by entry
    nonneg = (S_lower + S_upper) / 2 >= 0
    pi_lo, pi_up = np.where(nonneg, lo, up), np.where(nonneg, up, lo)
    d = np.where(nonneg, np.minimum(0.0, S_lower), np.maximum(0.0, S_upper))
    needed = {tuple(v) for v in np.concatenate([pi_lo.reshape(-1, len(lo)), pi_up.reshape(-1, len(lo))])}
    vertices = np.array(sorted(needed))
    xv, _ = solve_ivp_trajectories(loop, vertices, t, False, rtol, atol)
    Phi, _ = complex_step_values(loop, t, xv, None, vertices)
    row = {v: k for k, v in enumerate(map(tuple, vertices))}
    T, n_out = S_lower.shape[:2]
    lower, upper = np.empty((T, n_out)), np.empty((T, n_out))
    for k in range(T):
        for i in range(n_out):
            shift = d[k, i] @ (pi_lo[k, i] - pi_up[k, i])
            lower[k, i] = Phi[row[tuple(pi_lo[k, i])], k, i] - shift
            upper[k, i] = Phi[row[tuple(pi_up[k, i])], k, i] + shift
    return {"S_lower": S_lower, "S_upper": S_upper, "lower": lower, "upper": upper, "vertices": len(vertices)}


def accuracy_check(config: RunConfig, n_samples: int = 8, rtol: float = 1e-12, atol: float = 1e-14,
                   seed: int = 11) -> dict:
    """Bounds of both paths on ``n_samples`` Latin-hypercube samples; the largest difference of each
    over-approximation and of each sensitivity bound relative to the bound's width."""
    pr = config.problem
    P = latin_hypercube(pr.box, n_samples, seed)
    integ = config["integration"]
    start = time.perf_counter()
    fast = fast_over_approximation(config, P)
    t_fast = time.perf_counter() - start
    start = time.perf_counter()
    ref = reference_over_approximation(config, P, rtol, atol)
    t_ref = time.perf_counter() - start
    floor = 1e-3
    out: dict = {"samples": n_samples,
                 "fast_path": {"rtol": integ["rtol"], "atol": integ["atol"], "error_control": integ["error_control"],
                               "seconds": round(t_fast, 2),
                               "what": "batched DOP853 with compiled kernels and step, the description's stacking, "
                                       "sts_core.overapprox"},
                 "reference_path": {"rtol": rtol, "atol": atol, "seconds": round(t_ref, 2),
                                    "what": "scipy solve_ivp DOP853 on the model's NumPy closed forms, complex-step S^y and "
                                            "S^u, Proposition 1 written out"},
                 "vertices": {"fast": fast["vertices"], "reference": ref["vertices"]},
                 "width_floor": f"entries with width > {floor:g} x the component's largest width",
                 "max_difference_over_width": {}, "target": 1e-6}
    worst = 0.0
    for sym, _, sl in systems(config):
        row = {side: float(np.max(_relative(fast[side][:, sl], ref[side][:, sl], ref["lower"][:, sl],
                                            ref["upper"][:, sl], floor))) for side in ("lower", "upper")}
        worst = max(worst, row["lower"], row["upper"])
        # every entry, the small-width ones included, against its component's largest width
        largest = (ref["upper"][:, sl] - ref["lower"][:, sl]).max(axis=0)
        row["all_entries_over_largest_width"] = float(max(
            np.max(np.abs(fast[side][:, sl] - ref[side][:, sl]) / largest) for side in ("lower", "upper")))
        row["S_bounds"] = float(max(np.max(_relative(fast[f"S_{side}"][:, sl], ref[f"S_{side}"][:, sl],
                                                     ref["S_lower"][:, sl], ref["S_upper"][:, sl], floor))
                                    for side in ("lower", "upper")))
        out["max_difference_over_width"][sym] = row
    out["worst"] = worst
    out["meets_target"] = bool(worst <= 1e-6)
    return out


def _relative(fast: np.ndarray, ref: np.ndarray, ref_lower: np.ndarray, ref_upper: np.ndarray, floor: float) -> np.ndarray:
    """|fast − ref| / width over the entries whose width exceeds ``floor`` × the largest width of
    their component (at t0 every width is 0: x(t0) is fixed and S(t0) = 0)."""
    width = ref_upper - ref_lower
    axes = tuple(k for k in range(width.ndim) if k != 1)
    big = width > floor * width.max(axis=axes, keepdims=True)
    return np.abs(fast - ref)[big] / width[big]
