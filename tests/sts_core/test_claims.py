"""The headline results table, from constructed arrays."""

import numpy as np
import pytest

from sts_core.claims import _half_unit, claims_table, headline_claims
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
    assert len(rows) == 13
    assert by["θ1(tf) bounds within ±0.5° of vertical (90°)"].ours == pytest.approx(0.3)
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
    a = _arrays(dev_y_cm=6.0, dev_u=(1.0, 30.0, 16.0, 13.0), theta1_dev_deg=0.7)
    a["x_upper"][100, 1] = np.deg2rad(0.2)   # θ2 upper bound becomes positive
    a["x_lower"][200, 2] = np.deg2rad(-0.1)  # θ3 lower bound becomes negative
    V = np.zeros((3, T, 4))
    V[1, 5, 2] = 3.0
    V[2] = np.nan
    bad = containment(V, np.full((T, 4), -1.0), np.full((T, 4), 1.0))
    rows = headline_claims(**a, containment={"u": bad})
    failing = {r.claim.split(" ")[0] for r in rows if not r.holds}
    assert failing == {"θ1(tf)", "θ2", "θ3", "yCoM", "τs", "Fx", "every"}
    row = rows[-1]
    assert "1 of" in row.ours_text and "1 failed" in row.ours_text
    # a containment that is complete but has a failed sample does not hold either
    V[1, 5, 2] = 0.0
    rows = headline_claims(**a, containment={"u": containment(V, np.full((T, 4), -1.0), np.full((T, 4), 1.0))})
    assert not rows[-1].holds and rows[-1].ours == 100.0


def test_shapes_are_checked():
    a = _arrays()
    a["y_hat"] = a["y_hat"][:, :3]
    with pytest.raises(ValueError, match="y_hat"):
        headline_claims(**a)
