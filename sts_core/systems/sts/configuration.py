"""The STS plug-in's configuration: its TOML sections (``data/sts.toml``: parameters, motion, lqr), how
they are validated (each mistake a ConfigError naming the key) and build the problem description, and what
``sts-reach compare`` may change of a design (Q, R, S, W_u, the final pose, a tabulated gain)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...description import ProblemDescription
from ...parameters import ParameterBox
from ..configuration import ConfigError, Plugin, number as _number, read_toml, vector as _vector
from .lqr import check_gain_table
from .parameters import BUILTIN_GAINS, PARAM_NAMES, builtin_gain, paper_box
from .problem import STSProblem


def defaults() -> dict[str, dict]:
    """The paper's values of the sections this plug-in owns (``data/sts.toml``; its ``[[requirement]]``
    tables are the system's requirements, :func:`requirements`)."""
    data = read_toml("sts_core.systems.sts", "data/sts.toml")
    data.pop("requirement", None)
    return data


def requirements() -> tuple[dict, ...]:
    """The paper's statements about the motion as requirements (``data/sts.toml``'s ``[[requirement]]``)."""
    return tuple(read_toml("sts_core.systems.sts", "data/sts.toml").get("requirement", ()))


def _box(cfg: dict) -> ParameterBox:
    par = cfg["parameters"]
    explicit = [k for k in ("nominal", "lower", "upper") if k in par]
    if explicit and len(explicit) != 3:
        raise ConfigError(f"parameters: give all of nominal, lower and upper, or none (got {', '.join(explicit)})")
    try:
        if explicit:
            return ParameterBox(*(_vector(cfg, "parameters", k, 12) for k in ("nominal", "lower", "upper")),
                                names=PARAM_NAMES)
        if par["precision"] not in ("full", "printed"):
            raise ConfigError(f"parameters.precision: expected \"full\" or \"printed\", got {par['precision']!r}")
        return paper_box(par["precision"])
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(f"parameters.{exc}") from None


def problem_from_config(cfg: dict) -> STSProblem:
    box = _box(cfg)
    m, lqr, integ = cfg["motion"], cfg["lqr"], cfg["integration"]
    weights = {}
    for key in ("Q", "R", "S"):
        if key in lqr:
            value = lqr[key]
            try:
                weights[key] = np.asarray(value, dtype=float)
            except (TypeError, ValueError):
                raise ConfigError(f"lqr.{key}: not a numeric vector or matrix: {value!r}") from None
    gain_table = None
    if "gain" in lqr:
        gain_table = _gain(lqr["gain"])
        given = [k for k in ("Q", "R", "S") if k in lqr]
        if given:
            raise ConfigError(f"lqr.gain: a tabulated gain replaces the LQR, so lqr.{', lqr.'.join(given)} do not apply")
    try:
        return STSProblem(
            box=box,
            theta0_deg=tuple(_vector(cfg, "motion", "theta0_deg", 3)),
            final_theta2_deg=_number(cfg, "motion", "final_theta2_deg"),
            final_com=tuple(_vector(cfg, "motion", "final_com", 2)),
            tf=_number(cfg, "motion", "tf", positive=True),
            dt=_number(cfg, "motion", "dt", positive=True),
            input_weights=tuple(_vector(cfg, "lqr", "input_weights", 4)),
            rtol=_number(cfg, "integration", "rtol", positive=True),
            atol=_number(cfg, "integration", "atol", positive=True),
            gain_table=gain_table,
            **weights,
        )
    except ConfigError:
        raise
    except ValueError as exc:
        text = str(exc)
        section = {"Q": "lqr", "R": "lqr", "S": "lqr", "gain": "lqr", "input_weights": "lqr", "rtol": "integration",
                   "atol": "integration"}.get(text.split(":")[0].split("[")[0].split(".")[0], "motion")
        raise ConfigError(f"{section}.{text}") from None


def _gain(value) -> tuple[np.ndarray, np.ndarray]:
    """``lqr.gain``: the name of a shipped gain (``"authors-tcst"``), or a table ``{t = [...], K = [...]}``
    with K as (time, input, state) nested lists."""
    if isinstance(value, str):
        try:
            return builtin_gain(value)
        except ValueError as exc:
            raise ConfigError(f"lqr.{exc}") from None
    if not isinstance(value, dict) or set(value) != {"t", "K"}:
        raise ConfigError(f"lqr.gain: expected the name of a shipped gain ({', '.join(sorted(BUILTIN_GAINS))}) or a "
                          f"table with exactly the keys t and K, got {type(value).__name__}"
                          + (f" with keys {sorted(value)}" if isinstance(value, dict) else ""))
    try:
        return check_gain_table(value["t"], value["K"])
    except ValueError as exc:
        raise ConfigError(f"lqr.{exc}") from None


def build(cfg: dict) -> ProblemDescription:
    from dataclasses import replace

    from .plugin import description

    return replace(description(problem_from_config(cfg)), requirements=requirements())


STS_DESIGN_KEYS = ("Q", "R", "S", "Q_scale", "R_scale", "S_scale", "input_weights", "final_com", "final_theta2_deg",
                   "gain", "gain_file")
_SIZES = {"Q": 6, "R": 4, "S": 6}


def _scaled(key: str, W: np.ndarray, factor) -> np.ndarray:
    """W scaled by a number, or by diagonal factors f as D W D with D = diag(√f) (symmetry and
    definiteness kept; for a diagonal W, its entries times f)."""
    n = len(W)
    if isinstance(factor, (int, float)) and not isinstance(factor, bool):
        f = np.full(n, float(factor))
    elif isinstance(factor, list) and len(factor) == n and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in factor):
        f = np.asarray(factor, dtype=float)
    else:
        raise ValueError(f"{key}: expected a positive number or {n} positive factors, got {factor!r}")
    if not np.all(np.isfinite(f)) or np.any(f <= 0):
        raise ValueError(f"{key}: factors must be positive and finite, got {factor!r}")
    d = np.sqrt(f)
    return d[:, None] * W * d[None, :]


def sts_design(entry: dict, cfg: dict, folder: Path | None) -> dict[str, dict]:
    """A pool entry of the STS system → overrides of [lqr] and [motion] (None: a shared key that does not
    apply to the design): Q, R, S given (full, or diagonals) or as scalings of the shared ones
    (``Q_scale``: a number or one factor per diagonal entry), ``input_weights`` (W_u of
    eq:Allocation), the final pose, or a tabulated gain (``gain``: a shipped one by name;
    ``gain_file``: an .npz with ``t`` (n,) and ``K`` (n, 4, 6), relative to the pool file) in place
    of the LQR."""
    from .lqr import check_weights
    from .parameters import authors_data

    unknown = sorted(set(entry) - set(STS_DESIGN_KEYS))
    if unknown:
        raise ValueError(f"{unknown[0]!r}: unknown (known: name, note, {', '.join(STS_DESIGN_KEYS)})")
    lqr, motion = {}, {}
    paper = authors_data()
    base = {W: np.asarray(cfg["lqr"].get(W, paper[f"{W}1"]), dtype=float) for W in _SIZES}
    base = {W: np.diag(v) if v.ndim == 1 else v for W, v in base.items()}
    chosen = {}
    for W, n in _SIZES.items():
        if W in entry and f"{W}_scale" in entry:
            raise ValueError(f"{W}_scale: give {W} or {W}_scale, not both")
        if W in entry:
            try:
                value = np.asarray(entry[W], dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"{W}: not a numeric vector or matrix: {entry[W]!r}") from None
            if value.shape not in ((n,), (n, n)):
                raise ValueError(f"{W}: expected a {n}x{n} matrix or {n} diagonal entries, got shape {value.shape}")
            chosen[W] = W, np.diag(value) if value.ndim == 1 else value
        elif f"{W}_scale" in entry:
            chosen[W] = f"{W}_scale", _scaled(f"{W}_scale", base[W], entry[f"{W}_scale"])
    given = {W: m for W, (_, m) in chosen.items()}
    try:
        check_weights(*(given.get(W, base[W]) for W in _SIZES))
    except ValueError as exc:
        W = str(exc).split(":")[0]
        raise ValueError(f"{chosen.get(W, (W,))[0]}{str(exc)[len(W):]}") from None
    for W, m in given.items():
        lqr[W] = m.tolist()
    if given and "gain" in cfg["lqr"]:
        lqr["gain"] = None  # weights of its own: a shared tabulated gain does not apply
    if "gain" in entry and "gain_file" in entry:
        raise ValueError("gain_file: give gain or gain_file, not both")
    if ("gain" in entry or "gain_file" in entry) and chosen:
        first = next(iter(chosen.values()))[0]
        raise ValueError(f"{first}: a tabulated gain replaces the LQR, so its weights do not apply")
    if "gain" in entry or "gain_file" in entry:  # a tabulated gain: shared weights do not apply
        lqr.update({W: None for W in _SIZES if W in cfg["lqr"]})
    if "gain" in entry:
        if not isinstance(entry["gain"], str) or entry["gain"] not in BUILTIN_GAINS:
            raise ValueError(f"gain: expected the name of a shipped gain ({', '.join(sorted(BUILTIN_GAINS))}), "
                             f"got {entry['gain']!r}")
        lqr["gain"] = entry["gain"]
    if "gain_file" in entry:
        if not isinstance(entry["gain_file"], str):
            raise ValueError(f"gain_file: expected the path of an .npz file, got {entry['gain_file']!r}")
        path = Path(entry["gain_file"])
        path = path if path.is_absolute() or folder is None else folder / path
        try:
            with np.load(path) as npz:
                t, K = check_gain_table(npz["t"], npz["K"], tf=float(cfg["motion"]["tf"]))
        except (OSError, KeyError, ValueError, TypeError, AttributeError) as exc:
            raise ValueError(f"gain_file: {path}: not an .npz with arrays t and K ({exc})") from None
        lqr["gain"] = {"t": t.tolist(), "K": K.tolist()}  # the table itself: the configuration (and its hash) holds it
    if "input_weights" in entry:
        w = entry["input_weights"]
        if not isinstance(w, list) or len(w) != 4 or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 for v in w):
            raise ValueError(f"input_weights: expected 4 positive numbers (W_u of eq:Allocation), got {w!r}")
        lqr["input_weights"] = [float(v) for v in w]
    if "final_com" in entry:
        c = entry["final_com"]
        if not isinstance(c, list) or len(c) != 2 or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in c):
            raise ValueError(f"final_com: expected [xCoM, yCoM] in m, got {c!r}")
        motion["final_com"] = [float(v) for v in c]
    if "final_theta2_deg" in entry:
        v = entry["final_theta2_deg"]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"final_theta2_deg: expected a number of degrees, got {v!r}")
        motion["final_theta2_deg"] = float(v)
    return {k: v for k, v in (("lqr", lqr), ("motion", motion)) if v}


GENERATE_KEYS = ("count", "seed", "prefix", "Q_scale", "R_scale", "S_scale")


def sts_generate(gen: dict) -> list[dict]:
    """[generate] → pool entries: a Latin hypercube (scipy.stats.qmc) over log-uniform factors of each
    diagonal entry of Q, R and S (``Q_scale = [low, high]``; an absent range keeps the entries), as in
    the authors' ACC 2018 pool of diagonal designs."""
    from scipy.stats import qmc

    unknown = sorted(set(gen) - set(GENERATE_KEYS))
    if unknown:
        raise ValueError(f"{unknown[0]}: unknown key (known: {', '.join(GENERATE_KEYS)})")
    count, seed, prefix = gen.get("count"), gen.get("seed", 0), gen.get("prefix", "lhs-")
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f"count: expected a positive whole number of designs, got {count!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed: expected a non-negative whole number, got {seed!r}")
    if not isinstance(prefix, str):
        raise ValueError(f"prefix: expected a string, got {prefix!r}")
    ranges = {}
    for W, n in _SIZES.items():
        r = gen.get(f"{W}_scale")
        if r is None:
            continue
        if not isinstance(r, list) or len(r) != 2 or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 for v in r) or r[0] > r[1]:
            raise ValueError(f"{W}_scale: expected [low, high] with 0 < low <= high, got {r!r}")
        ranges[W] = (n, np.log10(r[0]), np.log10(r[1]))
    if not ranges:
        raise ValueError("Q_scale: give the range of at least one of Q_scale, R_scale, S_scale")
    dim = sum(n for n, _, _ in ranges.values())
    u = qmc.LatinHypercube(d=dim, seed=seed).random(count)
    out = []
    for i, row in enumerate(u):
        entry, k = {"name": f"{prefix}{i:04d}"}, 0
        for W, (n, lo, hi) in ranges.items():
            entry[f"{W}_scale"] = (10 ** (lo + (hi - lo) * row[k:k + n])).tolist()
            k += n
        out.append(entry)
    return out


def sts_space(cfg: dict) -> tuple:
    """The STS system's design variables: one factor per diagonal entry of Q, R and S (of the configuration's, the
    paper's by default; log-uniform in [0.1, 10] for a search), and W_u of the allocation itself (the paper's
    [1, 1, 10, 1] by default, within 0.1 to 10 times it)."""
    from ...modelling.declarations import DesignVariable

    out = [DesignVariable(f"{W}_scale", (1.0,) * n, (0.1,) * n, (10.0,) * n, "1", "log", "lqr")
           for W, n in _SIZES.items()]
    w = tuple(float(v) for v in cfg["lqr"]["input_weights"])
    out.append(DesignVariable("input_weights", w, tuple(0.1 * v for v in w), tuple(10 * v for v in w), "1", "log",
                              "allocation"))
    return tuple(out)


def sts_references(cfg: dict) -> list[dict]:
    """The designs a search of the STS system is measured against: the paper's, its baseline, and the controller
    the authors selected in their TCST study (ocnaar/STSRobustControl), the design to beat."""
    return [{"name": "paper"}, {"name": "authors TCST", "gain": "authors-tcst"}]


PLUGIN = Plugin("sts", defaults, build,
                frozenset({("parameters", "nominal"), ("parameters", "lower"), ("parameters", "upper"),
                           ("lqr", "Q"), ("lqr", "R"), ("lqr", "S"), ("lqr", "gain")}),
                design=sts_design, generate=sts_generate, space=sts_space, references=sts_references)
