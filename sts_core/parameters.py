"""A parameter box [p_lower, p_upper] with its nominal p̂, validated once, and the samplings of it
(a Latin hypercube for the sensitivity samples, i.i.d. uniform for the holdout set)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _as_vector(values, name: str, names: tuple[str, ...]) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric vector ({exc})") from None
    if arr.shape != (len(names),):
        raise ValueError(f"{name}: expected {len(names)} values ({', '.join(names)}), got shape {arr.shape}")
    for k in range(len(names)):
        if not np.isfinite(arr[k]):
            raise ValueError(f"{name}[{names[k]}]: must be finite, got {arr[k]}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class ParameterBox:
    """Nominal parameters p̂ and the uncertainty interval [p_lower, p_upper] of the named parameters.

    Validated once on construction: every value finite, p_lower <= p_hat <= p_upper, and (``positive``,
    as the STS model's masses, inertias and lengths must be) p_lower > 0, each error naming the parameter.
    """

    nominal: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    names: tuple[str, ...] = ()
    positive: bool = True

    def __post_init__(self) -> None:
        names = tuple(self.names)
        if not names or len(set(names)) != len(names) or not all(isinstance(n, str) and n for n in names):
            raise ValueError(f"names: need distinct non-empty parameter names, got {names}")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "nominal", _as_vector(self.nominal, "nominal", names))
        object.__setattr__(self, "lower", _as_vector(self.lower, "lower", names))
        object.__setattr__(self, "upper", _as_vector(self.upper, "upper", names))
        for k, name in enumerate(names):
            lo, nom, up = self.lower[k], self.nominal[k], self.upper[k]
            if self.positive and lo <= 0:
                raise ValueError(f"lower[{name}]: must be positive (a physical quantity), got {lo}")
            if lo > up:
                raise ValueError(f"lower[{name}] = {lo} is greater than upper[{name}] = {up}")
            if not lo <= nom <= up:
                raise ValueError(f"nominal[{name}] = {nom} lies outside the box [{lo}, {up}]")

    @property
    def width(self) -> np.ndarray:
        return self.upper - self.lower

    @property
    def n(self) -> int:
        return len(self.names)

    def corners(self) -> np.ndarray:
        """All 2**n vertices of the box, shape (2**n, n) (4096 × 12 for the paper); row k takes
        upper[j] where bit j of k is set."""
        bits = (np.arange(2**self.n)[:, None] >> np.arange(self.n)) & 1
        return np.where(bits == 1, self.upper, self.lower)

    def to_dict(self) -> dict[str, list[float]]:
        return {"nominal": self.nominal.tolist(), "lower": self.lower.tolist(), "upper": self.upper.tolist()}


def uniform_samples(box: ParameterBox, n: int, seed: int) -> np.ndarray:
    """``n`` i.i.d. uniform parameter vectors in the box, shape (n, n_p): the holdout set, whose
    independence the holdout bound (:func:`sts_core.refinement.holdout_bound`) needs."""
    if int(n) != n or n < 1:
        raise ValueError(f"n: number of samples must be a positive integer, got {n}")
    return np.random.default_rng(seed).uniform(box.lower, box.upper, size=(int(n), box.n))


def latin_hypercube(box: ParameterBox, n: int, seed: int) -> np.ndarray:
    """``n`` parameter vectors from a seeded Latin hypercube in the box (scipy.stats.qmc), shape (n, n_p)."""
    if int(n) != n or n < 1:
        raise ValueError(f"n: number of samples must be a positive integer, got {n}")
    from scipy.stats import qmc  # here: scipy.stats costs 0.6 s to import, and workers never sample

    sampler = qmc.LatinHypercube(d=box.n, rng=np.random.default_rng(seed))
    return qmc.scale(sampler.random(int(n)), box.lower, box.upper)
