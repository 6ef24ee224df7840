"""The paper's controller for a model file that asks for it (``nominal_input`` and ``lqr`` in place of
``control``): the finite-horizon LQR along the nominal motion, designed by the tool.

1. x̂(t): the model integrated at the nominal parameters p̂ under the nominal input û(t) (SciPy's DOP853, dense);
2. A(t) = ∂f/∂x, B(t) = ∂f/∂u along (x̂(t), û(t), p̂) (`eq:LTV`; exact, through the model's solves);
3. the Riccati equation backwards from P(tf) = S and K(t) = R⁻¹ B(t)ᵀ P(t) (`eq:Ric`, `eq:LQRgain`;
   :func:`sts_core.lqr.finite_horizon_lqr`, the solver the STS plug-in uses), Q, R, S the model's weights
   scaled by the design variables ``Q_scale``, ``R_scale``, ``S_scale`` (W' = D W D, D = diag(√f));
4. x̂ and K tabulated on a grid ten times finer than the output grid (where A and B are evaluated, in one
   batch, and interpolated linearly for the Riccati equation) as cubic Hermite signals of the model (x̂'s slopes
   f(x̂, û); K's by second-order differences of its values), and the loop closed by
   u = û(t) − K(t)(x − x̂(t)) with û the model's own ``nominal_input``: a closed loop differentiable between
   the model's own switches, which the integrator steps through at its order (linear tables put a kink at
   every node: 1,780 steps a sample and a global error 3–5× the containment tolerance on the three-link arm).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.integrate import solve_ivp
from threadpoolctl import threadpool_limits

from ..lqr import finite_horizon_lqr
from . import schedule as sched_mod
from .declarations import LQR_WEIGHTS, Declarations, ModelError, Signal
from .equations import trace_open_loop
from .program import jacobian_program, numpy_program, value_program

COMPUTED = ("x_hat", "K_lqr")  # the signals the LQR adds to the model
REFINE = 10  # the tabulation grid: this many steps per output step


def scaled_weights(decl: Declarations) -> dict[str, np.ndarray]:
    """Q, R, S with the factors of ``Q_scale``, ``R_scale``, ``S_scale`` this run takes."""
    out = {}
    for W in LQR_WEIGHTS:
        d = np.sqrt(np.asarray(decl.value(f"{W}_scale"), dtype=float))
        out[W] = d[:, None] * np.asarray(decl.lqr[W], dtype=float) * d[None, :]
    return out


def design(decl: Declarations, rtol: float = 1e-10, atol: float = 1e-12) -> Declarations:
    """``decl`` with its LQR designed: ``control`` = û − K (x − x̂) and the computed signals x_hat and K_lqr.

    On one BLAS thread: OpenBLAS's LU (Radau's Newton systems) rounds differently with its thread count, and a
    Dask worker (OMP_NUM_THREADS=1) got a K 1e-8 apart from the client's, trajectories 1.1e-6 rad/s apart."""
    with threadpool_limits(limits=1, user_api="blas"):
        return _design(decl, rtol, atol)


def _design(decl: Declarations, rtol: float, atol: float) -> Declarations:
    clash = [s.name for s in decl.signals if s.name in COMPUTED]
    if clash:
        raise ModelError(f"signals.{clash[0]}: a signal the LQR computes; name it otherwise")
    ol = trace_open_loop(decl)
    eq = ol.equations
    n_x, n_u = len(eq.x), len(ol.u)
    f = numpy_program(value_program(ol.arguments, ol.solves, list(ol.f)))
    jac = numpy_program(jacobian_program(ol.arguments, ol.solves, list(ol.f), (*eq.x, *ol.u), values=False))
    u_hat = numpy_program(value_program((eq.t, *eq.s, *eq.d), (), list(ol.u_hat)))
    data = sched_mod.pack(decl.signals)
    width = sched_mod.row_width(decl.signals)
    p_hat = decl.box.nominal
    d = [v for var in decl.design if var.kind == "constant" for v in decl.value(var.name)]

    def rows(t: np.ndarray) -> np.ndarray:
        t = np.ascontiguousarray(np.atleast_1d(t), dtype=float)
        out = np.empty((t.size, width))
        sched_mod.rows(t, data, out)
        return out

    def inputs(t: float) -> np.ndarray:
        return u_hat(*rows(t)[0], *d)

    def args(t: float, x: np.ndarray, u: np.ndarray) -> list:
        row = rows(t)[0]
        return [row[0], *x, *p_hat, *row[1:], *d, *u]

    x0 = decl.x0 if decl.x0_function is None else _x0(eq, p_hat)
    sol = solve_ivp(lambda t, x: f(*args(t, x, inputs(t))), (decl.t_eval[0], decl.t_eval[-1]), x0,
                    method="DOP853", rtol=rtol, atol=atol, dense_output=True)
    if not sol.success:
        raise ModelError(f"nominal_input: the model under its nominal input fails to integrate at the nominal "
                         f"parameters ({sol.message})")

    grid = np.linspace(decl.t_eval[0], decl.t_eval[-1], REFINE * (len(decl.t_eval) - 1) + 1)
    X = sol.sol(grid).T
    R_grid = rows(grid)
    U = u_hat(*R_grid.T, *d)
    J = jac(R_grid[:, 0], *X.T, *p_hat, *R_grid[:, 1:].T, *d, *U.T).reshape(len(grid), n_x, n_x + n_u)
    dX = np.broadcast_to(f(R_grid[:, 0], *X.T, *p_hat, *R_grid[:, 1:].T, *d, *U.T), (len(grid), n_x))

    def linearisation(t: float) -> tuple[np.ndarray, np.ndarray]:
        """A(t), B(t) linear between the grid's times (evaluated there at once)."""
        k = min(max(int(np.searchsorted(grid, t, side="right")) - 1, 0), len(grid) - 2)
        w = (t - grid[k]) / (grid[k + 1] - grid[k])
        Jt = (1 - w) * J[k] + w * J[k + 1]
        return Jt[:, :n_x], Jt[:, n_x:]

    W = scaled_weights(decl)
    try:
        riccati = finite_horizon_lqr(linearisation, W["Q"], W["R"], W["S"], float(decl.t_eval[0]),
                                     float(decl.t_eval[-1]))
    except (RuntimeError, ValueError) as exc:
        raise ModelError(f"lqr: {exc}") from None
    K = riccati.gain(grid, J[:, :, n_x:])
    names = decl.inputs.names
    states = decl.states.names
    nominal_input = decl.nominal_input

    def control(t, x, p, m):
        xh, k, uh = m.signal("x_hat"), m.signal("K_lqr"), nominal_input(t, m)
        return {u: uh[u] - sum(k[i, j] * (getattr(x, s) - xh[j]) for j, s in enumerate(states))
                for i, u in enumerate(names)}

    return replace(decl, control=control,
                   computed=(Signal("x_hat", grid, X, dX), Signal("K_lqr", grid, K, np.gradient(K, grid, axis=0,
                                                                                               edge_order=2))))


def _x0(eq, p_hat: np.ndarray) -> np.ndarray:
    return numpy_program(value_program(eq.p, (), list(eq.x0)))(*p_hat)
