"""Model files as a user runs them: `sts-reach run --model FILE` and ``[problem] model = "FILE"``, a store
tied to the model's equations, bad files refused in one line, the shipped pendulum against its
hand-written plug-in, and a wrong hand-written Jacobian named before any work."""

import json
import re
import textwrap
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from scipy.integrate import solve_ivp

from workflow.config import ConfigError, Plugin, RunConfig, register_plugin
from workflow.run.executors import SerialExecutor
from workflow.run.pipeline import run_analysis

from ..sts_core.test_modelling import MSD
from .conftest import sts_reach

SHORT = ["--samples", "20", "--validation-samples", "20"]
SYSTEMS = (("x", "state"), ("y", "output"), ("u", "input"))


def _bounds(store: Path, group: str = "falsified") -> tuple[np.ndarray, np.ndarray]:
    ds = xr.open_zarr(store, group=group, consolidated=False)
    return tuple(np.concatenate([ds[f"{s}_{side}"].transpose("time", d).values for s, d in SYSTEMS], axis=1)
                 for side in ("lower", "upper"))


def _msd_by_hand(t_eval: np.ndarray, m: float, c: float) -> np.ndarray:
    """[x, v, force, F] of the mass-spring-damper under its PD law, by SciPy (no sympy, no sts-reach)."""
    def rhs(t, z):
        F = -10 * (z[0] - 0.1 * np.sin(t)) - 4 * z[1]
        return [z[1], (F - c * z[1]) / m]

    z = solve_ivp(rhs, (t_eval[0], t_eval[-1]), [0.0, 0.0], t_eval=t_eval, rtol=1e-11, atol=1e-13).y.T
    F = -10 * (z[:, 0] - 0.1 * np.sin(t_eval)) - 4 * z[:, 1]
    return np.column_stack([z, m * z[:, 1], F])


def test_the_example_runs_from_the_command_line_and_contains_a_brute_force_grid(tmp_path):
    """The issue's contract verbatim, in a folder of its own: `sts-reach run --model msd.py` (the default
    500 + 500 samples); the final bounds contain a 9 × 9 grid of solve_ivp trajectories of the same equations
    written by hand (from 20 + 20 samples they miss some, by 6e-4 of the width: sampled bounds are not
    guaranteed); the report names the model's own components."""
    (tmp_path / "msd.py").write_text(MSD)
    proc = sts_reach("run", "--model", str(tmp_path / "msd.py"), "--store", str(tmp_path / "s.zarr"), "--serial",
                     "--out", str(tmp_path / "report"))
    assert "bounds confirmed" in proc.stderr
    lo, up = _bounds(tmp_path / "s.zarr")
    t = xr.open_zarr(tmp_path / "s.zarr", group="reference", consolidated=False)["time"].values
    for m in np.linspace(0.9, 1.1, 9):
        for c in np.linspace(0.4, 0.6, 9):
            V = _msd_by_hand(t, m, c)
            tol = 1e-9 + 1e-6 * np.maximum(np.abs(lo), np.abs(up))
            assert np.all((V >= lo - tol) & (V <= up + tol)), (m, c)
    summary = json.loads((tmp_path / "report" / "summary.json").read_text())
    assert summary["system"] == "msd" and list(summary["containment"]["x"]["fraction_inside_per_component"]) == ["x", "v"]
    md = (tmp_path / "report" / "summary.md").read_text()
    assert "paper" not in md.lower() and "LQR" not in md and "ours" not in md
    # no word of the STS system in the report of another model, its text or its numbers' names (the title's
    # "sts-reach" is the tool's name)
    words = set(re.findall(r"[A-Za-zθτ_ẋẏζ]+", (md + json.dumps(summary)).replace("sts-reach", "")))
    sts = {"STS", "sts", "CoM", "xCoM", "yCoM", "theta1", "theta2", "theta3", "tau_h", "tau_s", "F_x", "F_y", "θ1",
           "orthosis", "chair", "seat", "stand", "Narvaez", "DSCC", "TCST", "dzeta", "zeta", "hip", "shoulder"}
    assert words & sts == set()
    assert {"x", "v", "force", "The", "final", "bounds"} <= words  # what it does say


def test_a_changed_coefficient_refuses_the_store_naming_the_line(tmp_path):
    """The same model, one coefficient changed: the store made with the first is refused (exit 3), the
    differing equations and the line named, and left as it was."""
    model = tmp_path / "msd.py"
    model.write_text(MSD)
    args = ("run", "--model", str(model), "--store", str(tmp_path / "s.zarr"), "--serial", "--no-report", *SHORT)
    sts_reach(*args)
    before = (tmp_path / "s.zarr" / "zarr.json").read_bytes()
    model.write_text(MSD.replace("-10 * (x.x", "-12 * (x.x"))
    proc = sts_reach(*args, check=False)
    assert proc.returncode == 3
    assert "problem.model.equations: stored" in proc.stderr
    assert "problem.model.source: line 10: stored 'return {\"F\": -10 * (x.x" in proc.stderr
    assert (tmp_path / "s.zarr" / "zarr.json").read_bytes() == before
    model.write_text(MSD.replace("time = (0.0, 3.0, 0.01)", "time = (0.0, 3.0, 0.01)  # a comment"))
    again = sts_reach(*args)  # the same equations: the same store, nothing to recompute
    assert json.loads(again.stdout)["computed_chunks"] == {"samples": 0, "validation": 0, "corners": 0}


BAD = {
    "syntax": (("def control(t, x, p, m):", "def control(t, x, p, m)"), ":9: not valid Python"),
    "missing dynamics": (("def dynamics(t, x, u, p, m):\n    return {\"x\": x.v, \"v\": (u.F - p.c * x.v) / p.m}\n",
                          ""), ": dynamics: missing"),
    "no derivative": (("    return {\"x\": x.v, \"v\": (u.F - p.c * x.v) / p.m}", "    return {\"x\": x.v}"),
                      ": dynamics: no derivative for state 'v'"),
    "unknown parameter": (("p.c * x.v) / p.m}", "p.k * x.v) / p.m}"),
                          ": dynamics: unknown parameter 'k' in an expression"),
    "nominal outside": (('"m": (1.0, 0.9, 1.1, "kg")', '"m": (1.2, 0.9, 1.1, "kg")'),
                        ": parameters.m: nominal 1.2 lies outside its box [0.9, 1.1]"),
    "non-numeric bound": (('"m": (1.0, 0.9, 1.1, "kg")', '"m": (1.0, "low", 1.1, "kg")'),
                          ": parameters.m.lower: expected a number, got 'low'"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_a_bad_model_file_is_one_line_naming_the_file_and_the_key(tmp_path, case):
    (old, new), message = BAD[case]
    assert old in MSD
    model = tmp_path / "msd.py"
    model.write_text(MSD.replace(old, new))
    proc = sts_reach("run", "--model", str(model), "--store", str(tmp_path / "s.zarr"), "--serial", check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"sts-reach: configuration error: problem.model: {model.resolve()}")
    assert message in lines[0], lines[0]
    assert not (tmp_path / "s.zarr").exists()


@pytest.mark.parametrize("section, line", [
    ("parameters = 3", "model.parameters: expected a table of name = [nominal, lower, upper], got 3"),
    ("parameters = { k = [1.0, 0.9, 1.1] }", "model.parameters.k: not a parameter of the model (its parameters: "),
])
def test_a_bad_model_section_is_one_line_naming_the_key(tmp_path, section, line):
    (tmp_path / "msd.py").write_text(MSD)
    (tmp_path / "c.toml").write_text(f'[problem]\nmodel = "msd.py"\n\n[model]\n{section}\n')
    proc = sts_reach("run", "--config", str(tmp_path / "c.toml"), "--store", str(tmp_path / "s.zarr"), "--serial",
                     check=False)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert proc.stderr.startswith(f"sts-reach: configuration error: {line}"), proc.stderr
    assert not (tmp_path / "s.zarr").exists()


def test_a_store_needs_no_copy_of_its_model_file(tmp_path):
    """The configuration carries the file's text: with the file gone, the configuration rebuilds from the
    store (as a worker and `sts-reach report` do), `status` and `report` work, and the same run resumes."""
    model = tmp_path / "msd.py"
    model.write_text(MSD)
    store = tmp_path / "s.zarr"
    sts_reach("run", "--model", str(model), "--store", str(store), "--serial", "--no-report", *SHORT)
    model.unlink()
    stored = json.loads(json.loads((store / "zarr.json").read_text())["attributes"]["config"])
    assert RunConfig.from_dict(stored).description.name == "msd"
    assert json.loads(sts_reach("status", "--store", str(store)).stdout)["complete"]
    sts_reach("report", "--store", str(store), "--out", str(tmp_path / "report"))
    assert (tmp_path / "report" / "states.png").stat().st_size > 10_000


def test_the_pendulum_model_file_gives_its_hand_written_plug_ins_results(tmp_path):
    """The 49-line model file against the plug-in it replaces (tests/sts_core/pendulum_reference.py): the same
    sampled and final bounds to 1e-9 of each component's width, from the same samples."""
    from ..sts_core import pendulum_reference as reference

    register_plugin(Plugin("pendulum-by-hand", lambda: {}, lambda cfg: reference.problem(
        rtol=cfg["integration"]["rtol"], atol=cfg["integration"]["atol"])))
    common = {"sampling": {"samples": 24, "chunk_size": 8, "validation_samples": 32, "simulation_chunk_size": 16},
              "falsification": {"starts": 2, "max_calls": 3, "max_iterations": 2}}
    for name, problem in (("model", {"system": "pendulum"}), ("hand", {"system": "pendulum-by-hand"})):
        run_analysis(RunConfig.from_dict({**common, "problem": problem}), tmp_path / f"{name}.zarr", SerialExecutor(),
                     log=lambda m: None)
    for group in ("bounds", "falsified"):
        (lo_m, up_m), (lo_h, up_h) = _bounds(tmp_path / "model.zarr", group), _bounds(tmp_path / "hand.zarr", group)
        width = (up_h - lo_h).max(axis=0)  # each component's widest band
        assert np.max(np.abs(lo_m - lo_h) / width) < 1e-9 and np.max(np.abs(up_m - up_h) / width) < 1e-9, group
    assert json.loads(xr.open_zarr(tmp_path / "model.zarr", group="falsified", consolidated=False).attrs["record"])[
        "converged"]


def test_the_shipped_pendulum_configuration_runs_on_its_own(tmp_path):
    """`sts-reach run --config sts_core/systems/models/pendulum.toml`: it names its model file, relative to itself."""
    config = Path(__file__).resolve().parents[2] / "sts_core" / "systems" / "models" / "pendulum.toml"
    proc = sts_reach("run", "--config", str(config), "--store", str(tmp_path / "p.zarr"), "--serial", "--no-report",
                     *SHORT)
    assert "bounds confirmed" in proc.stderr
    attrs = json.loads((tmp_path / "p.zarr" / "zarr.json").read_text())["attributes"]
    assert json.loads(attrs["config"])["problem"]["model"]["file"] == str(config.parent / "pendulum.py")


def test_a_hand_written_jacobian_with_a_wrong_entry_is_refused_naming_it():
    """A plug-in whose ∂φ/∂p has one entry of the wrong sign (the pendulum's ∂ω̇/∂μ): refused when its
    configuration is built, before any work, the entry named."""
    import dataclasses

    from ..sts_core import pendulum_reference as reference

    class Wrong(reference.PendulumPD):
        def rhs_and_jacobians(self, sched, x, p):
            f, jx, jp = super().rhs_and_jacobians(sched, x, p)
            jp = jp.copy()
            jp[:, 1, 2] *= -1.0
            return f, jx, jp

    def build(cfg):
        d = reference.problem()
        return dataclasses.replace(d, system=Wrong(nominal=d.system.nominal))

    register_plugin(Plugin("pendulum-wrong", lambda: {}, build))
    with pytest.raises(ConfigError, match=r"^problem.system: 'pendulum-wrong': system \(ParametricSystem."
                                          r"rhs_and_jacobians\): the entry domega/dmu is .* but central differences"):
        RunConfig.from_dict({"problem": {"system": "pendulum-wrong"}})



def _doubled_dxb_dL(right):  # ∂xb/∂L of S^y doubled: read through S^x = 0 by the ∂/∂p check
    def wrong(x, S_x, p):
        out = np.array(right(x, S_x, p))
        out[..., 0, 1] *= 2.0
        return out
    return wrong


def _doubled_omega_row(right):  # S^u = ∂K/∂x S^x + ∂K/∂p with the ∂τ/∂ω part doubled
    def wrong(x, S_x, p):
        S = np.array(S_x, dtype=float)
        S[..., 1, :] *= 2.0
        return right(x, S, p)
    return wrong


@pytest.mark.parametrize("which, make_wrong, message", [
    ("output_sensitivity", _doubled_dxb_dL, r"output_sensitivity \(its ∂/∂p\): the entry dxb/dL is"),
    ("input_sensitivity", _doubled_omega_row, r"input_sensitivity \(its ∂/∂x\): the entry dtau/domega is"),
])
def test_a_static_maps_wrong_sensitivity_is_refused_naming_the_entry(which, make_wrong, message):
    """S^y with ∂xb/∂L doubled, and S^u with its ∂τ/∂ω part doubled: each refused by the central differences
    of the map itself, the entry named."""
    import dataclasses

    from ..sts_core import pendulum_reference as reference

    def build(cfg):
        d = reference.problem()
        return dataclasses.replace(d, **{which: make_wrong(getattr(d, which))})

    register_plugin(Plugin(f"pendulum-wrong-{which}", lambda: {}, build))
    with pytest.raises(ConfigError, match=message):
        RunConfig.from_dict({"problem": {"system": f"pendulum-wrong-{which}"}})

SIGNAL_MODEL = textwrap.dedent('''
    import numpy as np

    states = {"x": "m", "v": "m/s"}
    parameters = {"m": (1.0, 0.9, 1.1, "kg"), "c": (0.5, 0.4, 0.6, "N s/m")}
    inputs = {"F": "N"}
    outputs = {"x_out": "m"}
    x0 = {"x": 0.0, "v": 0.0}
    time = (0.0, 2.0, 0.01)
    signals = {"K": (np.linspace(0.0, 2.0, 21), [[10.0 + k, 4.0] for k in range(21)])}  # a gain designed elsewhere

    def control(t, x, p, m):
        K = m.signal("K")
        return {"F": m.where(t < 1.0, -K[0] * x.x - K[1] * x.v + 1.0, -K[0] * x.x - K[1] * x.v)}

    def dynamics(t, x, u, p, m):
        return {"x": x.v, "v": (u.F - p.c * x.v) / p.m}

    def output(t, x, u, p, m):
        return {"x_out": x.x}
''')


def test_a_tabulated_gain_and_a_switch_run_through_the_pipeline(tmp_path):
    """A gain K(t) tabulated on its own grid and a step in the input, as a user writes them: the run's final bounds
    contain the hand-written equations' solve_ivp trajectories at the box's corners."""
    (tmp_path / "gain.py").write_text(SIGNAL_MODEL)
    (tmp_path / "run.toml").write_text('[problem]\nmodel = "gain.py"\n\n[sampling]\nsamples = 16\n'
                                       'validation_samples = 16\n')
    sts_reach("run", "--config", str(tmp_path / "run.toml"), "--store", str(tmp_path / "g.zarr"), "--serial",
              "--no-report")
    lo, up = _bounds(tmp_path / "g.zarr")
    t = np.linspace(0.0, 2.0, 201)

    def rhs(s, z, m, c):
        k0 = 10.0 + 10.0 * s  # the tabulated gain, linear in t on its grid
        F = -k0 * z[0] - 4.0 * z[1] + (1.0 if s < 1.0 else 0.0)
        return [z[1], (F - c * z[1]) / m]

    for m in (0.9, 1.1):
        for c in (0.4, 0.6):
            z = np.concatenate([solve_ivp(rhs, span, z0, t_eval=t[(t >= span[0]) & (t <= span[1])], args=(m, c),
                                          rtol=1e-11, atol=1e-13).y.T
                                for span, z0 in (((0.0, 1.0), [0.0, 0.0]),)])
            tail = solve_ivp(rhs, (1.0, 2.0), z[-1], t_eval=t[t > 1.0], args=(m, c), rtol=1e-11, atol=1e-13).y.T
            z = np.concatenate([z, tail])
            F = -(10.0 + 10.0 * t) * z[:, 0] - 4.0 * z[:, 1] + np.where(t < 1.0, 1.0, 0.0)
            V = np.column_stack([z, z[:, 0], F])
            tol = 1e-7 + 1e-6 * np.maximum(np.abs(lo), np.abs(up))
            assert np.all((V >= lo - tol) & (V <= up + tol)), (m, c)
