"""The figure functions as a notebook uses them: open a store, draw onto an axis of one's own, and
get the Figure back, labelled from the problem description."""

from __future__ import annotations

import json

import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from sts_core.systems.sts import plugin as sts
from workflow.report import figures as F
from workflow.report import summary as S
from workflow.api import analyse, as_config, open_results
from workflow.report import run_report

from .test_report import _groups

PENDULUM = {"problem": {"system": "pendulum"},
            "sampling": {"samples": 20, "chunk_size": 10, "validation_samples": 16, "corners": False},
            "falsification": {"starts": 2, "max_calls": 3}}


@pytest.fixture(scope="module")
def pendulum(tmp_path_factory):
    store = tmp_path_factory.mktemp("pendulum") / "p.zarr"
    analyse(PENDULUM, store, serial=True)
    return store, as_config(PENDULUM).description


def test_a_panel_on_the_callers_axis(pendulum):
    store, desc = pendulum
    tree = open_results(store)
    fig = Figure()
    ax = fig.subplots()
    name = desc.states.names[0]
    out = F.time_series_figure(tree, "x", desc.states, ax=ax, select=name, max_drawn=5)
    assert out is fig and fig.axes == [ax]
    scale, unit = desc.states.display(0)
    assert ax.get_title() == f"{desc.states.label(0)}: {desc.states.long_names[0]}"
    assert ax.get_ylabel() == f"{desc.states.label(0)} [{unit}]" and ax.get_xlabel() == "time t [s]"
    ref, final = tree["reference"].ds, tree["falsified"].ds
    lines = {line.get_color(): [] for line in ax.get_lines()}
    for line in ax.get_lines():
        lines[line.get_color()].append(np.asarray(line.get_ydata()))
    np.testing.assert_allclose(lines[F.RED][0], scale * ref["x_hat"].sel(state=name).values)
    dashed = [np.asarray(line.get_ydata()) for line in ax.get_lines() if line.get_linestyle() == "--"]
    np.testing.assert_allclose(dashed[0], scale * final["x_lower"].sel(state=name).values)
    np.testing.assert_allclose(dashed[1], scale * final["x_upper"].sel(state=name).values)
    assert len(ax.collections[-1].get_segments()) == 5   # the validation trajectories drawn
    assert ax.get_legend() is not None
    with pytest.raises(ValueError, match="axes"):
        F.time_series_figure(tree, "x", desc.states, ax=ax)   # two states, one axis


def test_whole_figures_and_the_convergence_on_given_axes(pendulum):
    store, desc = pendulum
    tree = open_results(store)
    fig = F.time_series_figure(tree, "y", desc.outputs, title="outputs")
    visible = [a for a in fig.axes if a.get_visible()]
    assert len(visible) == len(desc.outputs)
    assert [a.get_title().split(":")[0] for a in visible] == [desc.outputs.label(k) for k in range(len(desc.outputs))]
    conv = S.convergence_summary(tree["convergence"].ds)
    own = Figure()
    axes = own.subplots(1, 2)
    assert F.convergence_figure(conv, ax=axes) is own and len(own.axes) == 2
    assert axes[0].get_xlabel() == "samples N of P_b" and len(axes[0].get_lines()) == 3


def test_a_system_without_claims_is_not_reported_against_the_paper(pendulum, tmp_path):
    store, _ = pendulum
    files = {p.name for p in run_report(store, tmp_path / "report")}
    assert {"states.png", "outputs.png", "inputs.png", "summary.json", "summary.md"} <= files
    assert not files & {"com_position.png", "com_velocity.png", "dzeta_effect.png"}
    md = (tmp_path / "report" / "summary.md").read_text()
    assert "paper" not in md.lower() and "fig:" not in md
    summary = json.loads((tmp_path / "report" / "summary.json").read_text())
    assert summary["claims"] == [] and summary["paper_timings_h"] is None and summary["system"] == "pendulum"
    assert {"claims", "containment", "trust", "convergence", "figures", "verdict"} <= set(summary)


def test_sts_boxes_and_the_d_zoom_on_given_axes():
    groups = _groups()
    data = S.report_data(groups)
    fig = Figure()
    ax = fig.subplots()
    assert F.com_boxes_figure(data, sts.OUTPUTS, ("xCoM", "yCoM"), ax=ax) is fig
    assert sum(isinstance(p, Rectangle) for p in ax.patches) == 6   # 3 times, sampled and falsified
    assert ax.get_xlabel() == f"{sts.OUTPUTS.label(0)} [m]" and ax.get_ylabel() == f"{sts.OUTPUTS.label(1)} [m]"
    # d of Proposition 1 from the engine: the compensation is never negative and d = 0 where it is 0
    k = sts.OUTPUTS.names.index("dyCoM")
    comp = S.compensation(groups, k)
    assert np.all(comp["correction"] >= 0)
    assert np.all((comp["correction"] == 0) == np.all(comp["d"] == 0, axis=1))
    fig2 = Figure()
    axes = fig2.subplots(2, 1)
    out = F.dzeta_effect_figure(data, sts.OUTPUTS, sts.PARAMETERS, "dyCoM", compensation=comp,
                                switches=S.d_switches(data.t, comp, (0.55, 0.70), sts.PARAMETERS.names), ax=axes)
    assert out is fig2 and axes[0].get_xlim() == pytest.approx((0.55, 0.70))
    assert axes[0].get_ylabel() == f"{sts.OUTPUTS.label(k)} [m/s]"
    t = data.t[(data.t >= 0.55 - 1e-9) & (data.t <= 0.70 + 1e-9)]
    np.testing.assert_allclose(axes[1].get_lines()[0].get_ydata(), np.interp(t, data.t, comp["correction"]))


def test_a_panel_title_names_a_component_once_unless_its_long_name_says_more():
    from sts_core.description import Components

    comps = Components(names=("q1", "tau"), units=("rad", "N m"), long_names=("q1", "joint torque"),
                       scale=(180 / np.pi, 1.0), display_units=("deg", "N m"))
    (t1, y1, s1), (t2, y2, _) = F.panels(comps)
    assert (t1, y1, s1) == ("q1", "q1 [deg]", pytest.approx(180 / np.pi))
    assert t2 == "tau: joint torque" and y2 == r"tau [N$\cdot$m]"
    fig = F.time_series_figure(_groups(), "x", sts.STATES)
    titles = [a.get_title() for a in fig.axes if a.get_title()]
    assert titles and all(t.split(": ")[0] != t.split(": ")[-1] for t in titles)
