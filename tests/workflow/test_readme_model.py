"""The README's model file as a user saves and runs it: `sts-reach run --model tracker.py` in its folder; its
final bounds contain a grid of solve_ivp trajectories of the same equations written here, and the
sensitivities start at S(t0) = ∂x0/∂p of its uncertain start; its reference is stored and drawn."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import xarray as xr
from scipy.integrate import solve_ivp

README = Path(__file__).resolve().parents[2] / "README.md"


def _tracker_by_hand(t: np.ndarray, m: float, c: float, start: float) -> np.ndarray:
    """[x, v, force, F] under F = −10 (x − 0.1 sin t) − 4 v (the nominal gains), from x(0) = start, v(0) = 0."""
    def rhs(tau, z):
        F = -10.0 * (z[0] - 0.1 * np.sin(tau)) - 4.0 * z[1]
        return [z[1], (F - c * z[1]) / m]

    z = solve_ivp(rhs, (t[0], t[-1]), [start, 0.0], t_eval=t, rtol=1e-11, atol=1e-13).y.T
    return np.column_stack([z, m * z[:, 1], -10.0 * (z[:, 0] - 0.1 * np.sin(t)) - 4.0 * z[:, 1]])


def test_the_readmes_tracker_contains_solve_ivp_trajectories_and_starts_its_sensitivities_at_dx0_dp(tmp_path):
    code = next(b for b in re.findall(r"^```python\n(.*?)^```", README.read_text(encoding="utf-8"), re.M | re.S)
                if b.startswith("# tracker.py"))
    (tmp_path / "tracker.py").write_text(code)
    proc = subprocess.run([sys.executable, "-m", "workflow.cli", "run", "--model", "tracker.py", "--serial"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "bounds confirmed" in proc.stderr
    store = tmp_path / "sts-reach.zarr"
    samples = xr.open_zarr(store, group="samples", consolidated=False)
    S0 = samples.S_x.isel(time=0).transpose("sample", "state", "param").values
    assert list(samples.param.values) == ["m", "c", "start"]
    np.testing.assert_array_equal(S0, np.broadcast_to([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]], S0.shape))
    fin = xr.open_zarr(store, group="falsified", consolidated=False)
    lo, up = (np.concatenate([fin[f"{s}_{side}"].transpose("time", d).values
                              for s, d in (("x", "state"), ("y", "output"), ("u", "input"))], axis=1)
              for side in ("lower", "upper"))
    t = fin.time.values
    tol = 1e-9 + 1e-6 * np.maximum(np.abs(lo), np.abs(up))
    for m in np.linspace(0.9, 1.1, 5):
        for c in np.linspace(0.4, 0.6, 5):
            for start in np.linspace(-0.01, 0.01, 5):
                V = _tracker_by_hand(t, m, c, start)
                assert np.all((V >= lo - tol) & (V <= up + tol)), (m, c, start)
    width = up - lo
    assert abs(width[0, 0] - 0.02) < 1e-9 and width[0, 1] == 0.0  # x(t0) spans the start's range, 2 cm; v(t0) = 0
    # its reference_motion(t, m), 0.1 sin t for x and none for v, is the store's and the report draws it dashed
    ref = xr.open_zarr(store, group="reference", consolidated=False).x_ref.transpose("time", "state").values
    np.testing.assert_allclose(ref[:, 0], 0.1 * np.sin(t), rtol=0, atol=1e-15)
    assert np.isnan(ref[:, 1]).all()
    from workflow import open_results
    from workflow.config import RunConfig
    from workflow.report.figures import time_series_figure

    states = RunConfig.from_dict({"problem": {"model": str(tmp_path / "tracker.py")}}).description.states
    fig = time_series_figure(open_results(store), "x", states)
    drawn = [ln for ln in fig.axes[0].lines if ln.get_label() == "reference"]
    assert len(drawn) == 1 and drawn[0].get_linestyle() == "--"
    np.testing.assert_array_equal(drawn[0].get_ydata(), ref[:, 0])
    assert not [ln for ln in fig.axes[1].lines if ln.get_label() == "reference"]  # none given for v
    assert "the model's reference" in [h.get_label() for h in fig.legends[0].legend_handles]

