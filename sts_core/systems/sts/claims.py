"""The paper's headline results next to ours (numerical application of the paper).

Each row: the claim, the paper's value as printed, ours, whether ours agrees, and the criterion
applied (stated in the row). A row that does not hold needs an explanation, not a silent tolerance.
Three kinds of claim, three criteria:

- **Values printed in the text** (the initial CoM (0.309, 0.6678) m, the CoM velocity (−0.13, 0.13)
  m/s at 1.75 s): properties of the reference, computed, not read off a figure. Read at the
  precision printed: agreement when ours lies within half a unit of the last printed digit.
- **Magnitudes "±X" read off a figure** (yCoM ±5 cm, ẏCoM ±2 cm/s, τs ±40 N·m, Fx ±10 N, Fy ±13 N:
  the largest deviation of the bounds from the reference): agreement when ours is within
  ``MAGNITUDE_RTOL`` = 20 % of X, |ours − X| ≤ 0.2·X (ratio ours/X in [0.8, 1.2]). A number read off
  a plot and printed as a round "±10" has no printed precision to check: the half-unit reading
  gives "13" ±0.5 (3.8 %) but "10" ±5 (50 %, anything from 5 to 15 N), so the verdict would depend
  on how many digits the authors happened to write. One relative tolerance treats every such claim
  alike. 20 % is a convention, a little tighter than the rounding of the coarsest of these numbers
  ("±2" covers 1.5–2.5, ±25 %); the ratio ours/X is printed in each row so that a reader can apply
  another. (On the default run it decides one row: Fx, 8.56 N against 10, −14 %.)
- **Inequalities** ("every validation trajectory inside"): checked exactly, as stated.

The paper's statements about the motion itself (θ2 never positive, θ3 never negative, θ1(tf) within ±0.5° of
vertical) are not claims about the bounds' size but requirements on every trajectory: they are the system's
requirements (``data/sts.toml``), answered holds, violated (with a counterexample) or undecided by
:mod:`sts_core.requirements`, in the report's requirements table. θ1(tf) is read about the vertical (90°), the
claim as printed; our reference ends at θ̂1(tf) = 90.21°, not 90° (the authors' ends at 90.0002°), so a
second requirement reads it about θ̂1(tf): the spread due to the parameters alone.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from decimal import Decimal
from typing import Any, Mapping, Sequence

import numpy as np

# Component order of sts_core.systems.sts.model: x = [θ1, θ2, θ3, θ̇1, θ̇2, θ̇3], y = [xCoM, yCoM, ẋCoM, ẏCoM],
# u = [τh, τs, Fx, Fy].


MAGNITUDE_RTOL = 0.2
"""Relative tolerance of the "±X" magnitudes read off the paper's figures (see the module docstring)."""


@dataclass(frozen=True)
class Claim:
    """One row. ``symbol``, ``component``, ``t``: where a claim on the bounds is decided (x, y or u; the
    component's name; the time), so that the report can name the parameters that dominate it; None for a
    claim on the reference or on the validation set."""

    claim: str
    paper: str
    ours: float | tuple[float, ...]
    ours_text: str
    holds: bool
    criterion: str
    symbol: str | None = None
    component: str | None = None
    t: float | None = None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["ours"] = list(self.ours) if isinstance(self.ours, tuple) else self.ours
        return d


def _half_unit(printed: str) -> float:
    """Half a unit of the last significant digit of a printed number: '5' → 0.5, '40' → 5, '0.13' → 0.005."""
    dec = Decimal(printed).normalize()
    return 0.5 * float(Decimal(1).scaleb(dec.as_tuple().exponent))


def _agrees(ours: float, printed: str) -> bool:
    """A value printed in the text, at its printed precision (half a unit of the last digit)."""
    return abs(ours - float(printed)) <= _half_unit(printed) * (1 + 1e-12)


def magnitude_agrees(ours: float, printed: float, rtol: float = MAGNITUDE_RTOL) -> bool:
    """A "±X" magnitude read off a figure: |ours − X| ≤ rtol·X."""
    return bool(np.isfinite(ours) and abs(ours - printed) <= rtol * abs(printed) * (1 + 1e-12))


def _max_deviation(lower: np.ndarray, upper: np.ndarray, ref: np.ndarray) -> tuple[float, int]:
    """The largest deviation of the bounds from the reference, and the time index where it is reached."""
    dev = np.maximum(upper - ref, ref - lower)
    k = int(np.argmax(dev))
    return float(dev[k]), k


def _containment_numbers(c: Any) -> tuple[float, str, bool]:
    """(fraction inside, details, no failed sample) from a Containment, its to_dict(), or a fraction."""
    if np.isscalar(c):
        return float(c), "", True
    get = c.get if isinstance(c, Mapping) else (lambda k: getattr(c, k))
    frac = get("fraction_inside")
    frac = float("nan") if frac is None else float(frac)
    n_failed = int(get("n_failed") or 0)
    return frac, f" ({get('n_outside')} of {get('n_points')} points outside, {n_failed} failed samples)", n_failed == 0


def headline_claims(
    t: np.ndarray,
    x_lower: np.ndarray, x_upper: np.ndarray,
    y_lower: np.ndarray, y_upper: np.ndarray,
    u_lower: np.ndarray, u_upper: np.ndarray,
    x_hat: np.ndarray, y_hat: np.ndarray, u_hat: np.ndarray,
    containment: Mapping[str, Any] | None = None,
    t_mid: float = 1.75,
) -> list[Claim]:
    """The headline rows from the over-approximations (x in rad, (T, 6); y (T, 4); u (T, 4)) and the
    references x̂, ŷ = ζ(x̂, p̂), û on the time grid ``t`` (T,).

    ``containment`` maps "x", "y", "u" to :class:`sts_core.validation.Containment` results, their
    ``to_dict()``, or a fraction inside in [0, 1]; rows for the missing ones are left out.
    """
    t = np.asarray(t, dtype=float)
    arrs = [np.asarray(a, dtype=float) for a in (x_lower, x_upper, y_lower, y_upper, u_lower, u_upper, x_hat, y_hat, u_hat)]
    x_lower, x_upper, y_lower, y_upper, u_lower, u_upper, x_hat, y_hat, u_hat = arrs
    T = t.size
    for name, a, n in (("x_lower", x_lower, 6), ("x_upper", x_upper, 6), ("x_hat", x_hat, 6),
                       ("y_lower", y_lower, 4), ("y_upper", y_upper, 4), ("y_hat", y_hat, 4),
                       ("u_lower", u_lower, 4), ("u_upper", u_upper, 4), ("u_hat", u_hat, 4)):
        if a.shape != (T, n):
            raise ValueError(f"{name}: expected shape ({T}, {n}), got {a.shape}")
    rows: list[Claim] = []

    x0, y0 = float(y_hat[0, 0]), float(y_hat[0, 1])
    rows.append(Claim("initial CoM (xCoM, yCoM) of the reference [m]", "(0.309, 0.6678)", (x0, y0),
                      f"({x0:.4f}, {y0:.5f})", _agrees(x0, "0.309") and _agrees(y0, "0.6678"),
                      "each coordinate within half a unit of the printed last digit"))

    def magnitude(label: str, deviation: tuple[float, int], scale: float, printed: float, unit: str, ref: str,
                  symbol: str, component: str) -> Claim:
        v = deviation[0] * scale
        return Claim(f"{label} bounds up to ±{printed:g} {unit} from {ref} [{unit}]", f"±{printed:g}", v,
                     f"±{v:.2f} ({v / printed:.2f} × the paper's)", magnitude_agrees(v, printed),
                     f"max_t |bound − {ref}| within {100 * MAGNITUDE_RTOL:g} % of {printed:g} {unit} "
                     f"([{(1 - MAGNITUDE_RTOL) * printed:g}, {(1 + MAGNITUDE_RTOL) * printed:g}]), a value read off a figure",
                     symbol=symbol, component=component, t=float(t[deviation[1]]))

    for label, name, k, scale, unit, printed in (("yCoM", "yCoM", 1, 100.0, "cm", 5.0),
                                                 ("ẏCoM", "dyCoM", 3, 100.0, "cm/s", 2.0)):
        rows.append(magnitude(label, _max_deviation(y_lower[:, k], y_upper[:, k], y_hat[:, k]), scale, printed, unit,
                              "the reference", "y", name))

    i_mid = int(np.argmin(np.abs(t - t_mid)))
    if abs(t[i_mid] - t_mid) <= 1e-9 * max(1.0, t_mid):  # only on a grid that has the paper's time
        vx, vy = float(y_hat[i_mid, 2]), float(y_hat[i_mid, 3])
        rows.append(Claim(f"CoM velocity reference at t = {t[i_mid]:g} s [m/s]", "(-0.13, 0.13)", (vx, vy),
                          f"({vx:.4f}, {vy:.4f})", _agrees(vx, "-0.13") and _agrees(vy, "0.13"),
                          "each component within ±0.005 m/s of the printed value"))

    for label, name, k, unit, printed in (("τs", "tau_s", 1, "N·m", 40.0), ("Fx", "F_x", 2, "N", 10.0),
                                          ("Fy", "F_y", 3, "N", 13.0)):
        rows.append(magnitude(label, _max_deviation(u_lower[:, k], u_upper[:, k], u_hat[:, k]), 1.0, printed, unit, "û",
                              "u", name))

    for name in ("x", "y", "u"):
        if containment is None or name not in containment or containment[name] is None:
            continue
        frac, extra, no_failed = _containment_numbers(containment[name])
        rows.append(Claim(f"every validation trajectory inside its {name} bounds [% of points inside]", "100",
                          100.0 * frac, f"{100.0 * frac:.4f}{extra}", bool(frac == 1.0 and no_failed),
                          "every (sample, time, component) point inside [r̲, r̄], and no failed sample"))
    return rows


def claims_table(rows: Sequence[Claim]) -> str:
    """Markdown table of :func:`headline_claims` rows."""
    lines = ["| claim | paper | ours | holds |", "|---|---|---|---|"]
    for r in rows:
        holds = "yes" if r.holds else "no"
        lines.append(f"| {r.claim} | {r.paper} | {r.ours_text} | {holds} |")
    return "\n".join(lines)
