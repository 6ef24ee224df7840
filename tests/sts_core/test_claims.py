"""The headline results table, from constructed arrays."""

import numpy as np
import pytest

from sts_core.systems.sts.claims import MAGNITUDE_RTOL, _half_unit, claims_table, headline_claims, magnitude_agrees
from sts_core.validation import containment

T = 351
t = np.linspace(0, 3.5, T)


def _arrays(dev_y_cm=4.8, dev_vy_cms=2.1, dev_u=(12.0, 41.0, 9.6, 13.2), theta1_dev_deg=0.3):
    s = np.sin(np.pi * t / 3.5)  # deviations grow to their maximum at mid-motion
    x_hat = np.zeros((T, 6))
    x_hat[:, 0] = np.pi / 2
    x_hat[:, 1] = np.deg2rad(-90 + 85 * t / 3.5)
    x_hat[:, 2] = np.deg2rad(90 - 85 * t / 3.5)
    x_lo, x_up = x_hat - np.deg2rad(1.0) * s[:, None], x_hat + np.deg2rad(1.0) * s[:, None]
    x_lo[-1, 0], x_up[-1, 0] = np.pi / 2 - np.deg2rad(theta1_dev_deg), np.pi / 2 + np.deg2rad(theta1_dev_deg / 2)
    y_hat = np.zeros((T, 4))
    y_hat[:, 0], y_hat[:, 1] = 0.309 * (1 - t / 3.5), 0.6678 + (0.974 - 0.6678) * t / 3.5
    y_hat[:, 2], y_hat[:, 3] = -0.13 * s, 0.13 * s
    dy = np.zeros((T, 4))
    dy[:, 1], dy[:, 3] = dev_y_cm / 100 * s, dev_vy_cms / 100 * s
    u_hat = np.ones((T, 4))
    du = np.asarray(dev_u)[None, :] * s[:, None]
    return dict(t=t, x_lower=x_lo, x_upper=x_up, y_lower=y_hat - dy, y_upper=y_hat + 0.5 * dy,
                u_lower=u_hat - 0.5 * du, u_upper=u_hat + du, x_hat=x_hat, y_hat=y_hat, u_hat=u_hat)


def test_half_unit_of_the_printed_precision():
    assert _half_unit("5") == 0.5 and _half_unit("40") == 5 and _half_unit("13") == 0.5
    assert _half_unit("0.13") == pytest.approx(0.005) and _half_unit("0.6678") == pytest.approx(5e-5)


def test_all_claims_hold():
    a = _arrays()
    V = np.zeros((3, T, 4))
    ok = containment(V, np.full((T, 4), -1.0), np.full((T, 4), 1.0))
    rows = headline_claims(**a, containment={"x": ok, "y": 1.0, "u": ok})
    by = {r.claim.split(" [")[0]: r for r in rows}
    assert all(r.holds for r in rows), [r for r in rows if not r.holds]
    assert len(rows) == 10  # θ1(tf), θ2 and θ3 are the system's requirements (test_requirements.py)
    assert not any(r.claim.startswith(("θ1", "θ2", "θ3")) for r in rows)
    assert by["yCoM bounds up to ±5 cm from the reference"].ours == pytest.approx(4.8, abs=1e-3)
    assert by["ẏCoM bounds up to ±2 cm/s from the reference"].ours == pytest.approx(2.1, abs=1e-3)
    assert by["τs bounds up to ±40 N·m from û"].ours == pytest.approx(41.0, abs=1e-3)
    assert by["initial CoM (xCoM, yCoM) of the reference"].ours == pytest.approx((0.309, 0.6678))
    vx, vy = by["CoM velocity reference at t = 1.75 s"].ours
    assert vx == pytest.approx(-0.13) and vy == pytest.approx(0.13)
    table = claims_table(rows)
    assert table.count("\n") == len(rows) + 1 and "| no |" not in table
    assert all(isinstance(r.to_dict(), dict) for r in rows)


def test_claims_that_fail():
    a = _arrays(dev_y_cm=6.5, dev_u=(1.0, 30.0, 12.5, 13.0), theta1_dev_deg=0.7)
    a["x_upper"][100, 1] = np.deg2rad(0.2)   # θ2 upper bound becomes positive
    a["x_lower"][200, 2] = np.deg2rad(-0.1)  # θ3 lower bound becomes negative
    V = np.zeros((3, T, 4))
    V[1, 5, 2] = 3.0
    V[2] = np.nan
    bad = containment(V, np.full((T, 4), -1.0), np.full((T, 4), 1.0))
    rows = headline_claims(**a, containment={"u": bad})
    failing = {r.claim.split(" ")[0] for r in rows if not r.holds}
    assert failing == {"yCoM", "τs", "Fx", "every"}
    row = rows[-1]
    assert "1 of" in row.ours_text and "1 failed" in row.ours_text
    # a containment that is complete but has a failed sample does not hold either
    V[1, 5, 2] = 0.0
    rows = headline_claims(**a, containment={"u": containment(V, np.full((T, 4), -1.0), np.full((T, 4), 1.0))})
    assert not rows[-1].holds and rows[-1].ours == 100.0
    # given as Containment.to_dict() (as the report passes it): the same verdicts
    as_dict = containment(V, np.full((T, 4), -1.0), np.full((T, 4), 1.0)).to_dict()
    rows = headline_claims(**a, containment={"u": as_dict})
    assert not rows[-1].holds and "1 failed" in rows[-1].ours_text


def test_magnitudes_within_a_stated_relative_tolerance():
    """"±X" read off a figure: |ours − X| ≤ 20 % of X, whatever the number of printed digits."""
    assert MAGNITUDE_RTOL == 0.2
    assert magnitude_agrees(8.0, 10) and magnitude_agrees(12.0, 10) and magnitude_agrees(10.4, 13)
    assert not magnitude_agrees(7.9, 10) and not magnitude_agrees(12.1, 10) and not magnitude_agrees(15.7, 13)
    assert not magnitude_agrees(float("nan"), 10)
    # the half-unit reading accepted 5–15 N for "±10 N"; now 5.5 N and 14.5 N fail, on the table too
    for fx in (5.5, 14.5):
        rows = headline_claims(**_arrays(dev_u=(12.0, 41.0, fx, 13.2)))
        row = next(r for r in rows if r.claim.startswith("Fx"))
        assert not row.holds and row.ours == pytest.approx(fx, abs=1e-3), row
        assert "20 %" in row.criterion and "[8, 12]" in row.criterion
    # ... and the default run's Fx (8.56 N, −14 %) holds, its τs (22.7 N·m, −43 %) and ẏCoM (2.98, +49 %) do not
    rows = {r.claim.split(" ")[0]: r for r in headline_claims(**_arrays(dev_vy_cms=2.98, dev_u=(12.0, 22.7, 8.56, 13.45)))}
    assert rows["Fx"].holds and rows["Fy"].holds and not rows["τs"].holds and not rows["ẏCoM"].holds


def test_shapes_are_checked():
    a = _arrays()
    a["y_hat"] = a["y_hat"][:, :3]
    with pytest.raises(ValueError, match="y_hat"):
        headline_claims(**a)
