"""The paper's system as a plug-in: the three-link STS model under the finite-horizon LQR
(`eq:Nonlinear`), its output map ζ (`eq:zeta`), the feedback law (`eq:feedback controller`), the
paper's headline claims, and the figures' labels."""

from __future__ import annotations

import math
from functools import partial

import numpy as np

from .claims import headline_claims
from .closed_loop import input_sensitivity
from .com import output_sensitivity, zeta
from ...description import Components, ProblemDescription
from .variables import INPUT_NAMES, INPUT_UNITS, OUTPUT_NAMES, OUTPUT_UNITS, STATE_NAMES, STATE_UNITS
from .parameters import PARAM_LONG_NAMES, PARAM_NAMES, PARAM_UNITS
from .problem import STSProblem

DEG = 180 / math.pi

PARAMETERS = Components(PARAM_NAMES, PARAM_UNITS, PARAM_LONG_NAMES,
                        labels=tuple(f"${n[0]}_{{{n[1:]}}}$" for n in PARAM_NAMES))
STATES = Components(
    STATE_NAMES, STATE_UNITS,
    ("link 1 (shanks) relative to the horizontal", "link 2 (thighs) relative to link 1",
     "link 3 (torso) relative to link 2", "angular velocity of link 1", "angular velocity of link 2",
     "angular velocity of link 3"),
    labels=(r"$\theta_1$", r"$\theta_2$", r"$\theta_3$", r"$\dot\theta_1$", r"$\dot\theta_2$", r"$\dot\theta_3$"),
    scale=(DEG,) * 6, display_units=("deg",) * 3 + ("deg/s",) * 3)
OUTPUTS = Components(
    OUTPUT_NAMES, OUTPUT_UNITS,
    ("horizontal position of the CoM", "vertical position of the CoM", "horizontal velocity of the CoM",
     "vertical velocity of the CoM"),
    labels=(r"$x_{CoM}$", r"$y_{CoM}$", r"$\dot x_{CoM}$", r"$\dot y_{CoM}$"))
INPUTS = Components(
    INPUT_NAMES, INPUT_UNITS,
    ("torque at the hips (PLLO)", "torque at the shoulders", "horizontal force at the shoulders",
     "vertical force at the shoulders"),
    labels=(r"$\tau_h$", r"$\tau_s$", r"$F_x$", r"$F_y$"), display_units=("N m", "N m", "N", "N"))


def _outputs(x: np.ndarray, p: np.ndarray) -> np.ndarray:
    return zeta(x, p[:, None, :])


def _output_sensitivity(x: np.ndarray, S_x: np.ndarray, p: np.ndarray) -> np.ndarray:
    return output_sensitivity(x, S_x, p[:, None, :])


def _inputs(sched, x: np.ndarray, p: np.ndarray) -> np.ndarray:
    from .closed_loop import STSClosedLoop

    return STSClosedLoop.feedback(sched, x)


def _input_sensitivity(K: np.ndarray, x: np.ndarray, S_x: np.ndarray, p: np.ndarray) -> np.ndarray:
    return input_sensitivity(K, S_x)


def _claims(t, x_lower, x_upper, y_lower, y_upper, u_lower, u_upper, reference, containment=None):
    return headline_claims(t, x_lower, x_upper, y_lower, y_upper, u_lower, u_upper, reference["x_hat"],
                           reference["y_hat"], reference["u_hat"], containment=containment)


def description(problem: STSProblem) -> ProblemDescription:
    """The STS reachability problem (:class:`~sts_core.systems.sts.problem.STSProblem`) as a problem description."""
    t = problem.t_eval
    cl = problem.closed_loop
    sched = cl.schedule(t)
    x_hat, u_hat, K = sched
    return ProblemDescription(
        name="sts", title="sit-to-stand of a three-link model with a powered lower limb orthosis, finite-horizon LQR",
        parameters=PARAMETERS, states=STATES, outputs=OUTPUTS, inputs=INPUTS, box=problem.box, t_eval=t, system=cl,
        output_map=_outputs, output_sensitivity=_output_sensitivity,
        input_map=partial(_inputs, sched), input_sensitivity=partial(_input_sensitivity, K),
        reference={"x_hat": x_hat, "u_hat": u_hat, "y_hat": zeta(x_hat, problem.box.nominal)},
        extra_reference={"K_lqr": (("time", "input", "state"), K, "input units per state units",
                                   "finite-horizon LQR gain K_LQR(t) (eq:LQRgain)" if problem.gain_table is None
                                   else "tabulated feedback gain K(t), in place of K_LQR")},
        claims=_claims, rtol=problem.rtol, atol=problem.atol)
