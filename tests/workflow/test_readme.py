"""Every ```python block of README.md and of docs/*.md runs, in order (the README first, then each page),
on a real store where the text expects it; every number they state of the default run is that run's."""

import re
from pathlib import Path

from workflow.config import RunConfig
from workflow.run.executors import SerialExecutor
from workflow.run.pipeline import run_analysis

REPO = Path(__file__).resolve().parents[2]
README = REPO / "README.md"
PAGES = [README, *sorted((REPO / "docs").glob("*.md")), REPO / "benchmarks" / "README.md"]
STORE = "sts-reach.zarr"  # the name the README opens (the default of `sts-reach run --store`)
COMPARE_STORE = "sts-reach-compare.zarr"  # the default of `sts-reach compare --store`
TUNE_STORE = "sts-reach-tune.zarr"  # the default of `sts-reach tune --store`
TINY_POOL = """
[run]
motion = { tf = 0.5 }
sampling = { samples = 6, validation_samples = 6, corners = false, chunk_size = 6, simulation_chunk_size = 6 }
falsification = { starts = 1, max_calls = 2 }

[[metric]]
name = "CoM at tf"
variable = "y"
components = ["xCoM", "yCoM"]
at = "tf"

[[design]]
name = "paper"

[[design]]
name = "Q x10"
Q_scale = 10.0
"""
TINY_SEARCH = TINY_POOL.split("[[design]]")[0] + """
[space]
Q_scale = [0.5, 2.0]

[budget]
designs = 4

[fidelity]
screen = 4
rungs = []
finalists = 1
"""
FENCE = re.compile(r"^```python[ \t]*\n(.*?)^```[ \t]*$", re.MULTILINE | re.DOTALL)


def python_blocks(text: str) -> list[tuple[int, str]]:
    """(line number of the block's first line of code, code) of every ```python block."""
    return [(text.count("\n", 0, m.start(1)) + 1, m.group(1)) for m in FENCE.finditer(text)]


def test_every_python_block_of_the_readme_runs(tmp_path, monkeypatch, tiny_config):
    blocks = [(page, line, code) for page in PAGES for line, code in python_blocks(page.read_text(encoding="utf-8"))]
    assert {page for page, _, _ in blocks} >= {README, REPO / "docs" / "model-files.md", REPO / "docs" / "dataset.md"}
    assert any(STORE in code for _, _, code in blocks)

    monkeypatch.chdir(tmp_path)
    run_analysis(RunConfig.from_file(tiny_config), tmp_path / STORE, SerialExecutor(), log=lambda m: None)
    if any(COMPARE_STORE in code for _, _, code in blocks):
        from workflow.design.compare import run_comparison
        from workflow.design.pool import load_pool

        (tmp_path / "pool.toml").write_text(TINY_POOL)
        run_comparison(load_pool(tmp_path / "pool.toml"), tmp_path / COMPARE_STORE, SerialExecutor(), log=lambda m: None)
    if any(TUNE_STORE in code for _, _, code in blocks):
        from workflow.design.tune import load_search, run_tune

        (tmp_path / "search.toml").write_text(TINY_SEARCH)
        run_tune(load_search(tmp_path / "search.toml"), tmp_path / TUNE_STORE, SerialExecutor(), log=lambda m: None)

    namespace: dict = {"__name__": "__readme__"}
    for page, line, code in blocks:
        first = code.splitlines()[0]
        if first.startswith("# ") and first.split(":")[0].endswith(".py"):  # a model file: written, as a user saves it
            (tmp_path / first[2:].split(":")[0]).write_text(code)
            continue
        # padded so that a traceback names the page's own line
        exec(compile("\n" * (line - 1) + code, str(page), "exec"), namespace)


def test_the_readme_states_the_default_runs_numbers(default_run):
    """Every number the README states of the default run (how far to trust the bounds, where we differ from
    the paper, Proposition 1's vertices), read from that run's report and store as a user runs it."""
    import json

    import numpy as np
    import xarray as xr

    store, report, _ = default_run
    text = " ".join(" ".join(p.read_text(encoding="utf-8") for p in PAGES).split()).replace("−", "-")  # one line
    s = json.loads((report / "summary.json").read_text())
    corners = s["corners_in_bounds"]
    leave = {sym: 100 * (1 - corners[sym]["trajectories_inside"]) for sym in ("x", "y", "u")}
    conv = s["convergence"]["rows"]
    assert (f"{leave['x']:.1f} % of the 4096 box corners leave the sampled x over-approximation somewhere (worst "
            f"excess {100 * corners['x']['worst_excess_relative']:.1f} % of the band width), {leave['y']:.1f} % "
            f"leave y and {leave['u']:.1f} % leave u ({100 * conv[-1]['corners_leaving_any']:.1f} % leave one of "
            "them)") in text
    record = json.loads(xr.open_zarr(store, group="falsified", consolidated=False).attrs["record"])
    assert len(record["rounds"]) == 1 and record["converged"]
    assert f"one round ({record['rounds'][0]['n_witnesses']} witnesses, {record['n_evidence']} new sensitivities" in text
    w = s["trust"]["widening"]
    assert (f"{100 * (w['x'] - 1):.2f} % (x), {100 * (w['y'] - 1):.2f} % (y) and {100 * (w['u'] - 1):.2f} % (u) "
            "wider") in text
    h = s["trust"]["holdout"]
    assert all(h[sym]["k"] == 0 for sym in ("x", "y", "u")) and h["M"] == 500
    assert f"k = 0 of 500 for x, y and u, so ε = {h['any']['epsilon']:.4f}" in text
    assert [r["N"] for r in conv] == [50, 100, 200, 500]
    widest = max(abs(r[f"width_{sym}"] - 1) for r in conv for sym in ("x", "y", "u"))
    assert f"the mean width is within {100 * widest:.2f} % of its 500-sample value from N = 50 on" in text
    assert (f"fall from {100 * conv[0]['corners_leaving_any']:.1f} % to {100 * conv[-1]['corners_leaving_any']:.1f} %"
            in text)
    claims = {r["claim"].split(" ")[0]: r for r in s["claims"]}
    com = claims["initial"]["ours"]
    assert f"initial CoM ({com[0]:.4f}, {com[1]:.5f}) m" in text
    req = {r["name"]: r for r in s["requirements"]}  # θ2, θ3 and θ1(tf) are the system's requirements now
    assert req["theta2 never positive"]["verdict"] == req["theta3 never negative"]["verdict"] == "holds"
    assert (f"θ2 ≤ {-req['theta2 never positive']['margin_lower']:.2f}°" in text
            and f"θ3 ≥ {req['theta3 never negative']['margin_lower']:.1f}°" in text)
    assert f"yCoM ±{claims['yCoM']['ours']:.2f} cm" in text
    v = claims["CoM"]["ours"]
    assert f"CoM velocity ({v[0]:.3f}, {v[1]:.3f}) m/s at 1.75 s" in text
    assert f"Fx ±{claims['Fx']['ours']:.1f} N" in text and f"Fy ±{claims['Fy']['ours']:.1f} N" in text
    final = xr.open_zarr(store, group="falsified", consolidated=False)
    lo, up = (np.rad2deg(final[f"x_{side}"].sel(state="theta1").values[-1] - np.pi / 2) for side in ("lower", "upper"))
    assert req["theta1 upright at tf"]["verdict"] == "violated"
    assert f"θ1(tf) lies in [{lo:+.2f}°, {up:+.2f}°] about vertical" in text
    dy = claims["ẏCoM"]
    assert dy["holds"] is False and f"ẏCoM deviates by up to {dy['ours']:.2f} cm/s, in a short spike at t = {dy['t']:g} s" in text
    tau = claims["τs"]
    assert tau["holds"] is False and f"τs deviates by up to {tau['ours']:.1f} N·m at t = {tau['t']:.2f} s" in text
    assert (sum(r["holds"] is False for r in s["claims"] if r.get("decides", True))
            + sum(r["verdict"] != "holds" for r in s["requirements"])) == 3  # "Three do not"
    vert = s["vertices"]
    assert f"{vert['distinct']} for x, y and u together ({vert['x']} for x), of {vert['one_per_bound']:,} (one per bound entry" in text
    b = xr.open_zarr(store, group="bounds", consolidated=False)
    sampled = np.rad2deg(b["x_lower"].sel(state="theta1").values[-1] - np.pi / 2), \
        np.rad2deg(b["x_upper"].sel(state="theta1").values[-1] - np.pi / 2)
    assert f"(sampled bounds: [{sampled[0]:+.2f}°, {sampled[1]:+.2f}°]" in text
