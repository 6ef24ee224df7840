"""The report: every figure as a valid PNG, summary.json / summary.md with the headline numbers.

Synthetic but schema-correct groups (names, dims and coordinates as in storage/schema.py): 20
validation samples on the paper's 351 times, bounds that contain them by construction.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from storage.schema import Schema
from sts_core.systems.sts import paper_problem
from sts_core.systems.sts.plugin import description
from sts_core.systems.sts import INPUT_NAMES, OUTPUT_NAMES, STATE_NAMES
from sts_core.falsification import Falsification, FalsificationRound
from workflow.report import write_report

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
ALL_FIGURES = ("states.png", "outputs.png", "com_position.png", "com_velocity.png", "inputs.png",
               "falsification.png", "dzeta_effect.png")
N_SAMPLES, T = 20, 351


SCHEMA = Schema(description(paper_problem(tf=0.5, dt=0.25)))  # the STS names and units


def _dataset(group: str, data: dict[str, np.ndarray], t: np.ndarray) -> xr.Dataset:
    spec = SCHEMA.variables[group]
    coords = {"time": ("time", t, {"units": "s", "long_name": "time"})}
    for dim, names in SCHEMA.coord_values.items():
        coords[dim] = (dim, np.array(names, dtype=object))
    ds = xr.Dataset(coords=coords)
    for name, values in data.items():
        dims, units, long_name = spec[name]
        ds[name] = xr.DataArray(values, dims=dims, attrs={"units": units, "long_name": long_name})
    return ds.drop_vars([c for c in ds.coords if c not in set().union(*(ds[v].dims for v in ds.data_vars))])


def _groups(seed: int = 0) -> dict[str, xr.Dataset]:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 3.5, T)
    s = (3 * (t / 3.5) ** 2 - 2 * (t / 3.5) ** 3)[:, None]          # the cubic blend Θ(t)
    ds_ = (6 * (t / 3.5) - 6 * (t / 3.5) ** 2)[:, None] / 3.5
    # reference (radians): θ from (90°, −90°, 90°) to roughly (90°, −5°, 10°)
    th0, th1 = np.deg2rad([90.0, -90.0, 90.0]), np.deg2rad([90.0, -5.0, 10.0])
    x_hat = np.hstack([th0 + (th1 - th0) * s, (th1 - th0) * ds_])
    x_hat[:, 0] += np.deg2rad(-3.0) * np.sin(np.pi * t / 3.5)
    y0, y1 = np.array([0.309, 0.6678]), np.array([0.0, 0.974])
    y_hat = np.hstack([y0 + (y1 - y0) * s, (y1 - y0) * ds_])
    u_hat = np.stack([-150 + 130 * s[:, 0], -155 + 130 * s[:, 0], -10 - 15 * np.sin(np.pi * t / 3.5),
                      125 + 40 * np.sin(np.pi * t / 3.5)], axis=1)
    K = np.broadcast_to(rng.normal(size=(4, 6)), (T, 4, 6)).copy()
    p_hat = np.linspace(1.0, 2.0, 12)

    shape = np.sin(np.pi * t / 3.5)[:, None] + t[:, None] / 3.5     # zero spread at t = 0 (single x0)
    def family(nominal, scale, spread_at_0=0.0):
        a = rng.uniform(-1, 1, size=(N_SAMPLES, 1, nominal.shape[1]))
        V = nominal[None] + scale * a * (shape[None] + spread_at_0)
        half = scale * (shape + spread_at_0) * 1.2
        return V, nominal - half, nominal + half
    x_scale = np.array([0.01, 0.02, 0.02, 0.02, 0.05, 0.05])
    x, xl, xu = family(x_hat, x_scale)
    y, yl, yu = family(y_hat, np.array([0.01, 0.03, 0.01, 0.01]), spread_at_0=np.array([1.0, 1.0, 0.0, 0.0]))
    u, ul, uu = family(u_hat, np.array([8.0, 20.0, 5.0, 6.0]))

    ref = _dataset("reference", {"x_hat": x_hat, "u_hat": u_hat, "y_hat": y_hat, "K_lqr": K, "p_hat": p_hat,
                                 "p_lower": 0.95 * p_hat, "p_upper": 1.05 * p_hat}, t)
    val = _dataset("validation", {"p": p_hat * rng.uniform(0.95, 1.05, size=(N_SAMPLES, 12)), "x": x, "y": y, "u": u,
                                  "status": np.zeros(N_SAMPLES, dtype=np.int8)}, t)

    def bounds(widen: float) -> dict[str, np.ndarray]:
        out = {}
        for sym, comp, lo, up in (("x", STATE_NAMES, xl, xu), ("y", OUTPUT_NAMES, yl, yu), ("u", INPUT_NAMES, ul, uu)):
            c, h = (lo + up) / 2, (up - lo) / 2 * widen
            out[f"{sym}_lower"], out[f"{sym}_upper"] = c - h, c + h
            S = rng.normal(size=(T, len(comp), 12))
            # a centre that changes sign along t (so that d switches and vertices flip, as in the paper)
            S += 2.0 * np.cos(2 * np.pi * t / 1.3)[:, None, None]
            out[f"S_{sym}_lower"], out[f"S_{sym}_upper"] = S - 1.0 * widen, S + 1.0 * widen
            out[f"{sym}_tight"] = np.zeros(T, dtype=np.int8)
        return out
    return {"reference": ref, "validation": val, "bounds": _dataset("bounds", bounds(1.0), t),
            "falsified": _dataset("falsified", bounds(1.1), t)}


def _check_png(path: Path) -> None:
    assert path.is_file(), path
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, f"{path.name} is not a PNG"
    assert len(data) > 20_000, f"{path.name} suspiciously small ({len(data)} bytes)"
    w, h = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert 500 <= w <= 3000 and 400 <= h <= 3000, (path.name, w, h)


def _falsification_object() -> Falsification:
    t = np.linspace(0.0, 3.5, T)
    J = 1e-3 * np.cos(t)
    rnd = FalsificationRound(index=0, time=3.51, start_times=np.array([1.7, 1.8]), J_best=np.array([0.2, 0.1]),
                             J_F_t=J, J_F_t_best=np.vstack([J, J]), n_samples=26, n_violating=0, n_failed=0,
                             n_widened=0, results=())
    S = np.zeros((T, 6, 12))
    return Falsification(S, S, (rnd,), True, 3.6)


@pytest.fixture(scope="module")
def groups():
    return _groups()


@pytest.fixture(scope="module")
def report(groups, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    paths = write_report(groups, out, falsification=_falsification_object(),
                         timings={"sensitivities": np.float64(1.5), "total": 4.25}, max_drawn=15)
    return out, paths, json.loads((out / "summary.json").read_text())


def test_every_figure_is_a_png(report):
    out, paths, summary = report
    names = {p.name for p in paths}
    assert names == set(ALL_FIGURES) | {"summary.json", "summary.md"}
    for name in ALL_FIGURES:
        _check_png(out / name)
    assert summary["figures"] == [n for n in ALL_FIGURES if n in summary["figures"]]
    assert set(summary["figures"]) == set(ALL_FIGURES)


def test_summary_numbers(report, groups):
    out, _, summary = report
    assert {"claims", "containment", "timings", "falsification", "figures", "notes", "dzeta_effect"} <= set(summary)
    for sym in ("x", "y", "u"):
        c = summary["containment"][sym]
        assert c["fraction_inside"] == 1.0 and c["trajectories_inside"] == 1.0 and c["n_outside"] == 0
        assert c["n_samples"] == N_SAMPLES
        for v in c["width_ratio_median"].values():
            assert v is None or v >= 1.0   # bounds 1.2 × the constructed spread, never tighter than the hull
    # the shipped claims path: the engine's headline claims on the final (falsified) bounds
    claims = {r["claim"].split(" [")[0]: r for r in summary["claims"]}
    for r in summary["claims"]:
        assert {"claim", "paper", "ours", "holds", "criterion"} <= set(r) and r["bounds"] == "falsified"
    com = claims["initial CoM (xCoM, yCoM) of the reference"]
    assert com["ours"] == pytest.approx([0.309, 0.6678]) and com["holds"] is True
    ref = groups["reference"]
    vel = next(r for k, r in claims.items() if k.startswith("CoM velocity reference"))
    k = int(np.argmin(np.abs(ref["time"].values - 1.75)))
    assert vel["ours"] == pytest.approx(ref["y_hat"].values[k, 2:4].tolist())
    b = groups["falsified"]
    dev = float(np.max(np.maximum(b["y_upper"].values[:, 1] - ref["y_hat"].values[:, 1],
                                  ref["y_hat"].values[:, 1] - b["y_lower"].values[:, 1])) * 100)
    row = claims["yCoM bounds up to ±5 cm from the reference"]
    assert row["ours"] == pytest.approx(dev) and row["holds"] is (abs(dev - 5) <= 1.0)
    assert not any(k.startswith(("θ1", "θ2", "θ3")) for k in claims)  # the system's requirements now
    for s in ("x", "y", "u"):
        r = claims[f"every validation trajectory inside its {s} bounds"]
        assert r["ours"] == 100.0 and r["holds"] is True
    assert summary["timings"] == {"sensitivities": 1.5, "total": 4.25}
    assert summary["falsification"]["ran"] is True and summary["falsification"]["n_rounds"] == 1
    assert summary["n_validation"] == N_SAMPLES and summary["n_validation_failed"] == 0
    assert summary["dzeta_effect"]["window_s"] == [0.55, 0.70]
    md = (out / "summary.md").read_text()
    assert "| claim | paper | ours | verdict" in md and "dzeta_effect.png" in md


def test_the_final_bounds_table_reads_the_refined_bounds_in_display_units(report, groups):
    """Every component's row: the falsified (final) bounds at t_f and their widest, in the display unit (deg for
    an angle stored in rad), and the table right after the verdict, before the claims and the diagnostics."""
    out, _, summary = report
    rows = summary["final_bounds"]
    assert [(r["symbol"], r["component"]) for r in rows] == (
        [("x", n) for n in STATE_NAMES] + [("y", n) for n in OUTPUT_NAMES] + [("u", n) for n in INPUT_NAMES])
    f, ref = groups["falsified"], groups["reference"]
    t = ref["time"].values
    theta2 = next(r for r in rows if r["component"] == "theta2")
    assert theta2["unit"] == "deg"
    assert theta2["upper_t_f"] == pytest.approx(np.degrees(f["x_upper"].values[-1, 1]), rel=1e-12)
    assert theta2["nominal_t_f"] == pytest.approx(np.degrees(ref["x_hat"].values[-1, 1]), rel=1e-12)
    width = np.degrees(f["x_upper"].values[:, 1] - f["x_lower"].values[:, 1])
    assert theta2["width_max"] == pytest.approx(width.max()) and theta2["t_width_max"] == t[np.argmax(width)]
    fy = next(r for r in rows if r["component"] == "F_y")
    assert fy["lower_t_f"] == pytest.approx(f["u_lower"].values[-1, 3]) and fy["unit"] == "N"
    md = (out / "summary.md").read_text()
    assert md.index("## The final bounds") < md.index("## Claims") < md.index("## Diagnostics of the method") < md.index("### Containment of the sampled bounds")
    assert f"| x | theta2 | {theta2['nominal_t_f']:.4g} deg | {theta2['lower_t_f']:.4g} deg |" in md


def test_violation_and_failure_are_counted(groups, tmp_path):
    g = dict(groups)
    val = groups["validation"].copy(deep=True)
    y = val["y"].values
    y[3, 100, 1] = groups["bounds"]["y_upper"].values[100, 1] + 0.01   # one point above its bound
    x = val["x"].values
    x[5, 50:, 0] = np.nan                                               # a failed integration
    val["status"].values[5] = 1
    g["validation"] = val
    del g["falsified"]
    paths = write_report(g, tmp_path, max_drawn=10)
    names = {p.name for p in paths}
    assert "falsification.png" not in names and not (tmp_path / "falsification.png").exists()
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert any("falsification.png skipped" in n for n in summary["notes"])
    assert summary["falsification"] == {"ran": False}
    assert summary["n_validation_failed"] == 1
    c = summary["containment"]
    # the engine's containment: the failed sample is counted, not dropped
    assert c["x"]["n_samples"] == N_SAMPLES and c["x"]["n_failed"] == 1 and c["x"]["fraction_inside"] == 1.0
    assert c["x"]["failed_samples"] == [5] and c["n_failed_samples"] == 1
    assert c["y"]["fraction_inside"] < 1.0 and c["y"]["n_outside"] == 1
    assert c["y"]["trajectories_inside"] == pytest.approx(1 - 1 / (N_SAMPLES - 1))
    rows = {r["claim"].split(" [")[0]: r for r in summary["claims"]}
    row = rows["every validation trajectory inside its y bounds"]
    assert row["holds"] is False and row["ours"] < 100.0 and row["bounds"] == "bounds"
    assert rows["every validation trajectory inside its x bounds"]["holds"] is False  # a failed sample
    for name in ALL_FIGURES:
        if name != "falsification.png":
            _check_png(tmp_path / name)


def test_given_claims_and_containment_are_reported_as_plain_json(groups, tmp_path):
    claims = [{"claim": "initial CoM xCoM", "paper": 0.309, "ours": np.float64(0.30912), "holds": np.bool_(True)},
              {"claim": "Fx deviation", "paper": 10.0, "ours": np.float32(8.5), "holds": False, "note": "a | b"}]
    containment = {"x": {"fraction_inside": np.float64(0.5), "width_ratio_median": np.array([1.5, np.nan])}}
    falsification = {"J_F": np.linspace(-1, 1, T), "time_per_time_step": np.full(T, 0.02), "converged": np.bool_(False)}
    write_report(groups, tmp_path, claims=claims, containment=containment, falsification=falsification, max_drawn=5)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["claims"][0] == {"claim": "initial CoM xCoM", "paper": 0.309, "ours": 0.30912, "holds": True}
    assert summary["claims"][1]["ours"] == pytest.approx(8.5)
    assert summary["containment"]["x"] == {"fraction_inside": 0.5, "width_ratio_median": [1.5, None]}
    assert summary["falsification"]["J_F_min"] == [-1.0]
    assert summary["falsification"]["details"] == {"converged": False}
    _check_png(tmp_path / "falsification.png")
    md = (tmp_path / "summary.md").read_text()
    assert "a \\| b" in md   # a pipe inside a cell does not break the table


def test_figures_drawn_on_dask_workers_are_the_ones_drawn_here(tmp_path):
    """`sts-reach run` draws its report's figures as tasks of its cluster (pickled figures, PNG bytes back):
    the same files, byte for byte, as drawn in this process; the summary is the same but for its timing."""
    from distributed import Client, LocalCluster

    from workflow.run.executors import DaskExecutor

    here, there = tmp_path / "here", tmp_path / "there"
    write_report(_groups(), here, falsification=_falsification_object(), max_drawn=5)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster) as client:
        paths = write_report(_groups(), there, falsification=_falsification_object(), max_drawn=5,
                             executor=DaskExecutor(client, show_progress=False))
    pngs = sorted(p.name for p in paths if p.suffix == ".png")
    assert pngs == sorted(p.name for p in here.glob("*.png")) and len(pngs) >= 6
    for name in pngs:
        assert (there / name).read_bytes() == (here / name).read_bytes(), name
    a, b = (json.loads((d / "summary.json").read_text()) for d in (here, there))
    a.pop("report_seconds"), b.pop("report_seconds")
    assert a == b
