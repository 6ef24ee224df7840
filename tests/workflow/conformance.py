"""A conformance check in the spirit of scikit-learn's ``check_estimator``: the whole shipped
pipeline on any problem description, with properties every system must have.

:func:`check_problem` registers the plug-in, runs the analysis serially and on a Dask cluster
(threads, so that the plug-in registered here is seen by the workers), and checks that

- both executors give the same store, bit for bit;
- every group has the shapes, dimension names, coordinates, units and long names the description says;
- the reference group holds the description's reference;
- the final over-approximation contains every trajectory the run simulated (P_b, P_s, the corners,
  the refinement's points), within the containment tolerance;
- the report is written and its verdict matches the refinement's record.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import xarray as xr
from scipy.linalg import expm

from sts_core.description import Components, ProblemDescription
from sts_core.parameters import ParameterBox
from workflow.api import analyse, open_results
from workflow.config import Plugin, register_plugin
from workflow.report import run_report

from ..sts_core.toy_systems import AffineSystem

SYMBOLS = (("x", "state"), ("y", "output"), ("u", "input"))


def _stack(ds: xr.Dataset, fmt: str) -> np.ndarray:
    return np.concatenate([ds[fmt.format(s)].transpose(..., d).values for s, d in SYMBOLS], axis=-1)


def _values(ds: xr.Dataset) -> np.ndarray:
    V = np.concatenate([ds[s].transpose("sample", "time", d).values for s, d in SYMBOLS], axis=-1)
    V[ds["status"].values != 0] = np.nan
    return V


TOLERANCE = (1e-6, 1e-9)  # (rtol, atol): inside when lower − tol ≤ v ≤ upper + tol, tol = atol + rtol·max(|lower|, |upper|)


def _outside(V: np.ndarray, lo: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Per trajectory, whether it leaves [lo, up] beyond TOLERANCE (written here, apart from sts_core.validation)."""
    rtol, atol = TOLERANCE
    tol = atol + rtol * np.maximum(np.abs(lo), np.abs(up))
    with np.errstate(invalid="ignore"):
        return np.any((V < lo - tol) | (V > up + tol), axis=(1, 2))


def check_problem(system: Plugin | dict, config: dict, tmp_path: Path, leaks: bool = False) -> xr.DataTree:
    """Run ``system`` (a plug-in, or a [problem] table: a built-in system's name or a model file) with
    ``config`` (TOML sections, besides [problem]) through every check; return the serial run's results.
    ``leaks``: the settings are such that known trajectories leave the sampled bounds in each of x, y and u
    (asserted), so that the containment checks have something to find."""
    from distributed import Client, LocalCluster

    if isinstance(system, Plugin):
        register_plugin(system)
        system = {"system": system.name}
    cfg = {**config, "problem": system}
    serial = analyse(cfg, tmp_path / "serial.zarr", serial=True)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        dask = analyse(cfg, tmp_path / "dask.zarr", client=client)
    for group in serial.children:
        for node in (serial[group], *serial[group].children.values()):
            other = dask[node.path]
            for name, var in node.ds.variables.items():
                assert var.values.tobytes() == other.ds[name].values.tobytes(), f"{node.path}/{name}"

    from workflow.config import RunConfig

    d: ProblemDescription = RunConfig.from_dict(cfg).description
    check_jacobians_by_differences(d)
    sizes = d.sizes
    for node in serial.subtree:
        for name, var in node.ds.data_vars.items():
            text = var.dtype.kind in "OUST"  # words (a verdict, a reason) have a long_name and no unit
            assert (text or var.attrs.get("units")) and var.attrs.get("long_name"), f"{node.path}/{name}"
            for dim in var.dims:
                if dim in sizes:
                    assert var.sizes[dim] == sizes[dim], f"{node.path}/{name}: {dim}"
    for dim, comp in (("state", d.states), ("output", d.outputs), ("input", d.inputs), ("param", d.parameters)):
        assert [str(v) for v in serial["bounds"].ds[dim].values] == list(comp.names)
    ref = serial["reference"].ds
    for key in ("x_hat", "y_hat", "u_hat"):
        np.testing.assert_array_equal(ref[key].values, d.reference[key])
    np.testing.assert_array_equal(serial["samples"].ds["S_x"].shape, (config["sampling"]["samples"], sizes["time"],
                                                                      sizes["state"], sizes["param"]))

    final = serial["falsified"].ds if "falsified" in serial.children else serial["bounds"].ds
    lo, up = _stack(final, "{}_lower"), _stack(final, "{}_upper")
    known = {g: _values(serial[g].ds) for g in ("validation", "corners") if g in serial.children}
    samples = serial["samples"].ds
    known["samples"] = d.values(samples["x"].values, samples["p"].values)
    n_checked = 0
    for g, V in known.items():
        ok = np.all(np.isfinite(V), axis=(1, 2))
        assert not np.any(_outside(V[ok], lo, up)), f"{g}: trajectories outside the final bounds"
        n_checked += int(ok.sum())
    assert n_checked >= config["sampling"]["samples"] + config["sampling"].get("validation_samples", 0)
    if leaks:  # the sampled bounds miss known trajectories in each of x, y, u, and the refinement saw exactly those
        sampled = serial["bounds"].ds
        record = json.loads(serial["falsified"].attrs["record"])
        found = record["rounds"][0]["found"]
        for sym, _ in SYMBOLS:
            sl = d.slices[sym]
            for g, V in known.items():
                ok = np.all(np.isfinite(V), axis=(1, 2))
                count = int(_outside(V[ok][:, :, sl], _stack(sampled, "{}_lower")[:, sl],
                                     _stack(sampled, "{}_upper")[:, sl]).sum())
                assert found.get(g, {"counts": {sym: 0}})["counts"][sym] == count, (g, sym)
                if g == "corners":
                    assert count > 0, f"{sym}: no corner leaves the sampled bounds; the check would find nothing"

    check_sensitivity_group(serial, d)

    out = tmp_path / "report"
    run_report(tmp_path / "serial.zarr", out)
    summary = json.loads((out / "summary.json").read_text())
    if "falsified" in serial.children:
        record = json.loads(serial["falsified"].attrs["record"])
        assert summary["trust"]["confirmed"] == record["converged"]
    assert (out / "states.png").stat().st_size > 10_000
    return open_results(tmp_path / "serial.zarr")


def check_jacobians_by_differences(d: ProblemDescription, n: int = 4) -> None:
    """∂φ/∂x, ∂φ/∂p of the closed loop and the static maps' S^y, S^u against central differences written here
    (apart from sts_core.derivatives, which the run calls), at n random points of the box and the grid."""
    rng = np.random.default_rng(11)
    P = rng.uniform(d.box.lower, d.box.upper, (n, d.box.n))
    k = rng.integers(1, len(d.t_eval), n)
    x_hat = d.reference["x_hat"]
    X = x_hat[k] + 1e-3 * (np.ptp(x_hat, axis=0) + 1e-3) * rng.standard_normal((n, x_hat.shape[1]))
    sched_all = d.system.schedule(d.t_eval[k])
    for i in range(n):
        sched = tuple(np.asarray(a)[i] for a in sched_all)
        x, p = X[i:i + 1], P[i:i + 1]
        _, jx, jp = d.system.rhs_and_jacobians(sched, x, p)
        for z, J, which in ((x, jx, "x"), (p, jp, "p")):
            for j in range(z.shape[1]):
                h = 1e-6 * max(abs(z[0, j]), 1e-2)
                plus, minus = z.copy(), z.copy()
                plus[0, j] += h
                minus[0, j] -= h
                args = (plus, p) if which == "x" else (x, plus)
                args_m = (minus, p) if which == "x" else (x, minus)
                fd = (d.system.rhs(sched, *args) - d.system.rhs(sched, *args_m)) / (2 * h)
                np.testing.assert_allclose(J[0, :, j], fd[0], rtol=1e-5, atol=1e-7 * (np.abs(fd).max() + 1),
                                           err_msg=f"dphi/d{which}[{j}] at t = {d.t_eval[k[i]]}")
    Xt = x_hat[None] + 1e-3 * (np.ptp(x_hat, axis=0) + 1e-3) * rng.standard_normal((n,) + x_hat.shape)
    for value, sens in ((d.output_map, d.output_sensitivity), (d.input_map, d.input_sensitivity)):
        S = rng.standard_normal(Xt.shape + (d.box.n,))
        got = sens(Xt, S, P)
        # S^v = dv/dx S + dv/dp: one directional difference per parameter column q, along x: S[..., q], p: e_q
        for q in range(d.box.n):
            h = 1e-6
            dp = np.zeros_like(P)
            dp[:, q] = h * np.maximum(np.abs(P[:, q]), 1e-2)
            step = dp[:, q][:, None, None]
            fd = (value(Xt + step * S[..., q], P + dp) - value(Xt - step * S[..., q], P - dp)) / (2 * step)
            np.testing.assert_allclose(got[..., q], fd, rtol=1e-5, atol=1e-7 * (np.abs(fd).max() + 1),
                                       err_msg=f"static map sensitivity, column {q}")


def check_sensitivity_group(tree: xr.DataTree, d: ProblemDescription) -> None:
    """The ``sensitivity`` group against NumPy's estimators over the stored samples (S^y and S^u from the
    description's maps), computed here from P_b's x and S_x, apart from the chunks' sums the pipeline
    reduces: ν = mean of S², the DGSM bound with np.var, ρ² with np.corrcoef, and the width shares from
    the final sensitivity bounds."""
    samples, gsa = tree["samples"].ds, tree["sensitivity"].ds
    ok = samples["status"].values == 0
    x, S_x, p = samples["x"].values[ok], samples["S_x"].values[ok], samples["p"].values[ok]
    V, S = d.values(x, p), d.stacked_sensitivities(x, S_x, p)
    width = d.box.upper - d.box.lower
    final = tree["falsified"].ds if "falsified" in tree.children else tree["bounds"].ds
    S_lo, S_up = (np.concatenate([final[f"S_{s}_{side}"].transpose("time", dim, "param").values for s, dim in SYMBOLS],
                                 axis=1) for side in ("lower", "upper"))
    for sym, dim in SYMBOLS:
        sl = d.slices[sym]
        nu = np.mean(S[:, :, sl] ** 2, axis=0)
        np.testing.assert_allclose(gsa[f"dgsm_{sym}"].transpose("time", dim, "param").values, nu, rtol=1e-9, atol=0)
        var = np.var(V[:, :, sl], axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            bound = width**2 * nu / (np.pi**2 * var[..., None])
        varies = var > 1e-12 * np.max(var)  # where rounding in the variance does not dominate
        got = gsa[f"total_upper_{sym}"].transpose("time", dim, "param").values
        np.testing.assert_allclose(got[varies], bound[varies], rtol=1e-6)
        assert np.all(np.isnan(got[np.ptp(V[:, :, sl], axis=0) == 0]))
        rho2 = np.array([[[np.corrcoef(V[:, t, sl][:, i], p[:, j])[0, 1] ** 2 if varies[t, i] else np.nan
                           for j in range(p.shape[1])] for i in range(var.shape[1])] for t in range(var.shape[0])])
        first = gsa[f"first_lower_{sym}"].transpose("time", dim, "param").values
        np.testing.assert_allclose(first[varies], rho2[varies], rtol=1e-6, atol=1e-12)
        lo, up = S_lo[:, sl], S_up[:, sl]
        centre = (lo + up) / 2
        d_comp = np.where(centre >= 0, np.minimum(lo, 0), np.maximum(up, 0))
        terms = width * (np.maximum(np.abs(lo), np.abs(up)) + 2 * np.abs(d_comp))
        share = gsa[f"width_share_{sym}"].transpose("time", dim, "param").values
        positive = terms.sum(axis=-1) > 0
        np.testing.assert_allclose(share[positive], terms[positive] / terms[positive].sum(axis=-1, keepdims=True),
                                   rtol=1e-12)
        assert gsa[f"eigenvalues_{sym}"].sizes["mode"] == len(d.parameters)


class AffineClosedLoop(AffineSystem):
    """ẋ = A x + B p, x(0) = x0 (A Hurwitz): x(t; p) = e^{At} x0 + G(t) B p, G = A⁻¹(e^{At} − I), so
    S^x = G B does not depend on p and the reachable set's interval hull is attained at box corners."""


C = np.array([[1.0, 1.0], [2.0, -1.0], [0.0, 3.0]])    # y = C x + D p
D = np.array([[0.0, 0.0, 1.0], [0.5, 0.0, 0.0], [0.0, -1.0, 0.0]])
K = np.array([[1.5, -0.5]])                             # u = −K x + E p
E = np.array([[0.0, 2.0, 0.0]])
LOWER, UPPER, NOMINAL = np.array([0.5, -1.0, 2.0]), np.array([1.5, 1.0, 3.0]), np.array([1.0, 0.0, 2.5])


def affine_exact_hull(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The exact interval hull of [x, y, u] over the box at each t, (T, 6), in closed form."""
    sys = AffineClosedLoop()
    A_inv = np.linalg.inv(sys.A)
    lo, up = [], []
    for ti in t:
        Et = expm(sys.A * ti)
        a_x, b_x = Et @ sys.x0, A_inv @ (Et - np.eye(2)) @ sys.B  # x = a_x + b_x p
        a = np.concatenate([a_x, C @ a_x, -K @ a_x])
        b = np.concatenate([b_x, C @ b_x + D, -K @ b_x + E])
        centre, half = (LOWER + UPPER) / 2, (UPPER - LOWER) / 2
        lo.append(a + b @ centre - np.abs(b) @ half)
        up.append(a + b @ centre + np.abs(b) @ half)
    return np.array(lo), np.array(up)


def _affine_description(cfg: dict) -> ProblemDescription:
    t = np.linspace(0.0, 2.0, 41)
    sys = AffineClosedLoop()
    from sts_core.sensitivity import integrate

    x_hat = integrate(sys, NOMINAL[None], t, sensitivities=False).x[0]
    comp = lambda names, unit: Components(names, (unit,) * len(names), names)  # noqa: E731
    return ProblemDescription(
        name="affine", title="affine closed loop with an exact reachable set",
        parameters=comp(("a", "b", "c"), "1"), states=comp(("x1", "x2"), "1"), outputs=comp(("y1", "y2", "y3"), "1"),
        inputs=comp(("u1",), "1"), box=ParameterBox(NOMINAL, LOWER, UPPER, names=("a", "b", "c"), positive=False),
        t_eval=t, system=sys,
        output_map=lambda x, p: x @ C.T + (p @ D.T)[:, None, :],
        output_sensitivity=lambda x, S, p: np.einsum("ij,ktjq->ktiq", C, S) + D,
        input_map=lambda x, p: -x @ K.T + (p @ E.T)[:, None, :],
        input_sensitivity=lambda x, S, p: -np.einsum("ij,ktjq->ktiq", K, S) + E,
        reference={"x_hat": x_hat, "y_hat": x_hat @ C.T + NOMINAL @ D.T, "u_hat": -x_hat @ K.T + NOMINAL @ E.T})


AFFINE = Plugin("affine-test", lambda: {}, _affine_description)
