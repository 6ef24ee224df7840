"""A problem description's derivatives against central differences of its own functions, at a few points
of the box and of the reference trajectory: ∂φ/∂x and ∂φ/∂p of the closed loop (`eq:sensitivity system`),
and the static maps' sensitivities S^y (`eq:sensitivity y`) and S^u (`eq:sensitivity u reduced`). A
hand-written Jacobian with a wrong entry is refused before any work, the entry named."""

from __future__ import annotations

import numpy as np

from .description import ProblemDescription


def _central(fn, z: np.ndarray, h: np.ndarray) -> np.ndarray:
    """d fn / d z by central differences of steps h (z's shape): fn(z) (..., *out) for z (..., d) → (..., *out, d),
    the leading axes of z those of fn's values."""
    cols = []
    for j in range(z.shape[-1]):
        dz = np.zeros_like(z)
        dz[..., j] = h[..., j]
        diff = fn(z + dz) - fn(z - dz)
        cols.append(diff / (2 * h[..., j].reshape(h.shape[:-1] + (1,) * (diff.ndim - h.ndim + 1))))
    return np.stack(cols, axis=-1)


def _compare(what: str, given: np.ndarray, fd: np.ndarray, rows, cols, where: str, rtol: float) -> None:
    scale = np.maximum(np.abs(fd).max(), np.abs(given).max())
    bad = np.abs(given - fd) > rtol * scale + 1e-9 * np.maximum(np.abs(fd), 1.0)
    if bad.any():
        k = tuple(int(i) for i in np.argwhere(bad)[0])
        r, c = k[-2], k[-1]
        raise ValueError(f"{what}: the entry d{rows[r]}/d{cols[c]} is {given[k]:.6g} {where(k)}, but central "
                         f"differences of the system's own values give {fd[k]:.6g}: a wrong derivative")


def check_derivatives(d: ProblemDescription, n_points: int = 3, seed: int = 0, rtol: float = 1e-4) -> None:
    """Raise ValueError naming the first entry of ∂φ/∂x, ∂φ/∂p, ∂ζ/∂x, ∂ζ/∂p, ∂K/∂x or ∂K/∂p that central
    differences contradict, at ``n_points`` parameter vectors of the box and as many times of the grid
    (the states: the reference's there, slightly moved)."""
    rng = np.random.default_rng(seed)
    box, t = d.box, d.t_eval
    names = {"x": d.states.names, "p": d.parameters.names, "y": d.outputs.names, "u": d.inputs.names}
    P = box.lower + rng.uniform(0.05, 0.95, (n_points, box.n)) * box.width
    k_t = np.sort(rng.choice(np.arange(1, len(t)), size=min(n_points, len(t) - 1), replace=False))
    x_hat = np.asarray(d.reference["x_hat"], dtype=float)
    spread = np.maximum(np.ptp(x_hat, axis=0), 1e-3 * np.maximum(np.abs(x_hat).max(axis=0), 1.0))
    X = x_hat[k_t] + 1e-2 * spread * rng.standard_normal((len(k_t), x_hat.shape[1]))
    hx = 1e-6 * np.maximum(np.abs(X), spread)
    hp = 1e-6 * np.maximum(np.abs(P), box.width)
    sched_all = d.system.schedule(t[k_t])
    system = d.system
    for i, k in enumerate(k_t):
        sched = tuple(np.asarray(a)[i] for a in sched_all)
        x, p = X[i:i + 1].repeat(len(P), axis=0), P
        _, jx, jp = system.rhs_and_jacobians(sched, x, p)

        def where(idx, _t=t[k]):
            return f"at t = {_t:g}, p = {P[idx[0]].tolist()}"

        _compare("system (ParametricSystem.rhs_and_jacobians)", np.asarray(jx),
                 _central(lambda z: system.rhs(sched, z, p), x, np.repeat(hx[i:i + 1], len(P), axis=0)),
                 names["x"], names["x"], where, rtol)
        _compare("system (ParametricSystem.rhs_and_jacobians)", np.asarray(jp),
                 _central(lambda z: system.rhs(sched, x, z), p, hp), names["x"], names["p"], where, rtol)
    # the static maps on the whole grid, at states near the reference's: S^{y,u}(S^x) = ∂ζ/∂x S^x + ∂ζ/∂p
    n_x, n_p = len(names["x"]), len(names["p"])
    Xt = x_hat[None] + 1e-2 * spread * rng.standard_normal((len(P),) + x_hat.shape)
    hxt = 1e-6 * np.maximum(np.abs(Xt), spread)
    for what, value, sens, rows in (("output_sensitivity", d.output_map, d.output_sensitivity, names["y"]),
                                    ("input_sensitivity", d.input_map, d.input_sensitivity, names["u"])):
        zero = np.zeros(Xt.shape + (n_p,))
        dp = np.asarray(sens(Xt, zero, P))  # S^x = 0: ∂·/∂p, (k, T, m, n_p)
        fd_p = _central(lambda z: value(Xt, z), P, hp)

        def where(idx):
            return f"at t = {t[idx[1]]:g}, p = {P[idx[0]].tolist()}"

        _compare(f"{what} (its ∂/∂p)", dp, fd_p, rows, names["p"], where, rtol)
        dx = np.empty(dp.shape[:-1] + (n_x,))
        for j in range(n_x):  # S^x with a 1 in row j of column 0: column 0 gives ∂·/∂x_j + ∂·/∂p_0
            S = zero.copy()
            S[..., j, 0] = 1.0
            dx[..., j] = np.asarray(sens(Xt, S, P))[..., 0] - dp[..., 0]
        fd_x = _central(lambda z: value(z, P), Xt, hxt)
        _compare(f"{what} (its ∂/∂x)", dx, fd_x, rows, names["x"], where, rtol)

