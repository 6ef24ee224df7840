"""The conformance check on every shipped system and on an affine system whose reachable set is
exact, so that a wrong slice of the stacked [x, y, u] or a wrong map cannot pass."""

import numpy as np
import pytest

from sts_core.grid import grid_hull
from workflow.config import RunConfig, plugin_for

from scipy.linalg import expm

from .conformance import AFFINE, C, D, E, K, LOWER, UPPER, AffineClosedLoop, affine_exact_hull, check_problem

SMALL = {"sampling": {"samples": 24, "chunk_size": 8, "validation_samples": 32, "simulation_chunk_size": 16},
         "falsification": {"starts": 2, "max_calls": 3, "max_iterations": 2}}


@pytest.fixture(scope="module")
def affine(tmp_path_factory):
    """The affine system through every check of check_problem (its serial and dask runs, the Jacobians, the
    attributes), once for the two tests that read its results."""
    return check_problem(AFFINE, SMALL, tmp_path_factory.mktemp("affine"))


def test_affine_system_gives_its_exact_reachable_set(affine):
    """S^x does not depend on p, so Proposition 1 is exact: the pipeline's x, y and u
    over-approximations equal the closed-form interval hull (to the integration tolerance)."""
    tree = affine
    lo, up = affine_exact_hull(tree["reference"].ds["time"].values)
    for group in ("bounds", "falsified"):
        ds = tree[group].ds
        got_lo = np.concatenate([ds["x_lower"].values, ds["y_lower"].values, ds["u_lower"].values], axis=1)
        got_up = np.concatenate([ds["x_upper"].values, ds["y_upper"].values, ds["u_upper"].values], axis=1)
        scale = np.abs(up - lo).max(axis=0)
        np.testing.assert_allclose(got_lo, lo, rtol=0, atol=1e-6 * scale.max())
        np.testing.assert_allclose(got_up, up, rtol=0, atol=1e-6 * scale.max())
        assert np.all(ds["x_tight"].values[1:] == 1)  # every compensation d is 0 after t0
    assert list(tree["bounds"].ds["output"].values) == ["y1", "y2", "y3"]


def test_affine_system_gives_its_closed_form_sensitivity_analysis(affine):
    """S^x = A⁻¹(e^{At} − I) B does not depend on p: ν = S² exactly, the width shares are |S_ij| w_j / Σ_j,
    and C = E_t[S̃ᵀS̃] in closed form (σ from the stored variances)."""
    tree = affine
    gsa = tree["sensitivity"].ds
    t = gsa["time"].values
    system = AffineClosedLoop()
    A_inv = np.linalg.inv(system.A)
    S_x = np.stack([A_inv @ (expm(system.A * ti) - np.eye(2)) @ system.B for ti in t])  # (T, 2, 3)
    S = {"x": S_x, "y": np.einsum("ij,tjq->tiq", C, S_x) + D, "u": -np.einsum("ij,tjq->tiq", K, S_x) + E}
    width = UPPER - LOWER
    for sym, dim in (("x", "state"), ("y", "output"), ("u", "input")):
        scale = np.abs(S[sym]).max()
        np.testing.assert_allclose(gsa[f"dgsm_{sym}"].transpose("time", dim, "param").values, S[sym] ** 2, rtol=0,
                                   atol=1e-6 * scale**2)
        terms = (np.abs(S[sym]) * width)[1:]  # t0: S^x = 0, no width
        share = gsa[f"width_share_{sym}"].transpose("time", dim, "param").values[1:]
        np.testing.assert_allclose(share, terms / terms.sum(axis=-1, keepdims=True), atol=1e-6)
        sigma = np.sqrt(gsa[f"variance_{sym}"].transpose("time", dim).values.mean(axis=0))
        St = S[sym] / sigma[None, :, None] * width
        expected = np.einsum("tiq,tir->qr", St, St) / len(t)
        np.testing.assert_allclose(gsa[f"active_matrix_{sym}"].values, expected, rtol=1e-5, atol=1e-9 * expected.max())


def test_pendulum_bounds_contain_its_reachable_set_on_an_exhaustive_grid(tmp_path):
    """The second system: the final over-approximation contains the hull of 17³ trajectories the run
    never saw (the exhaustive grid), and is at most 20 % wider than it (median over time)."""
    tree = check_problem({"system": "pendulum"}, SMALL, tmp_path)
    d = RunConfig.from_dict({"problem": {"system": "pendulum"}}).description
    lo, up = grid_hull(d, 17)
    ds = tree["falsified"].ds
    got_lo = np.concatenate([ds["x_lower"].values, ds["y_lower"].values, ds["u_lower"].values], axis=1)
    got_up = np.concatenate([ds["x_upper"].values, ds["y_upper"].values, ds["u_upper"].values], axis=1)
    tol = 1e-9 + 1e-6 * np.maximum(np.abs(got_lo), np.abs(got_up))
    assert np.all(got_lo <= lo + tol) and np.all(got_up >= up - tol)
    width, true = got_up - got_lo, up - lo
    ratio = np.nanmedian(width[1:] / np.where(true[1:] > 0, true[1:], np.nan), axis=0)
    # measured: 1.00 (θ, ω, xb, τ), 1.05–1.11 (yb, vxb, vyb) with 24 samples and the refinement's widening
    assert np.all(ratio < 1.2), ratio


@pytest.mark.parametrize("system", ["sts"])
def test_sts_passes_the_conformance_check(tmp_path, system):
    """With the 4,096 corners, which leave the sampled bounds in x, y and u (113, 53, 115 of them): the check
    has trajectories to find, and the final bounds must contain them all."""
    cfg = {**SMALL, "motion": {"tf": 0.5}, "sampling": {**SMALL["sampling"], "corners": True,
                                                        "simulation_chunk_size": 512}}
    tree = check_problem(plugin_for(system), cfg, tmp_path, leaks=True)
    assert tree["samples"].ds.sizes["param"] == 12 and tree["corners"].ds.sizes["sample"] == 4096


def test_the_second_system_runs_from_the_command_line(tmp_path):
    """`sts-reach run --config` with [problem] system = "pendulum", as a user runs it: its own report,
    with its own names and no figure or claim of the paper."""
    import json

    from .conftest import sts_reach

    cfg = tmp_path / "pendulum.toml"
    cfg.write_text('[problem]\nsystem = "pendulum"\n\n[sampling]\nsamples = 20\nvalidation_samples = 40\n'
                   '\n[falsification]\nstarts = 2\nmax_calls = 3\n')
    proc = sts_reach("run", "--config", str(cfg), "--store", str(tmp_path / "p.zarr"), "--serial",
                     "--out", str(tmp_path / "report"))
    assert "bounds confirmed" in proc.stderr
    summary = json.loads((tmp_path / "report" / "summary.json").read_text())
    assert summary["system"] == "pendulum" and summary["claims"] == []
    assert list(summary["containment"]["x"]["fraction_inside_per_component"]) == ["theta", "omega"]
    assert {"states.png", "outputs.png", "inputs.png"} <= set(summary["figures"])
    assert not {"com_position.png", "dzeta_effect.png"} & set(summary["figures"])
    assert "paper" not in (tmp_path / "report" / "summary.md").read_text().lower()
