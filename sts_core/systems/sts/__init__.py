"""The paper's system: the three-link sit-to-stand model of a powered lower limb orthosis and its user
under a finite-horizon LQR — the model (`eq:EulerLagrange`), motion planning, input allocation, the
LQR, the closed loop, the CoM output map, the paper's parameters and claims — and its plug-in
(:func:`.plugin.description`)."""

from .closed_loop import STSClosedLoop
from .com import output_sensitivity, zeta, zeta_and_jacobians
from .dynamics import f, f_and_jacobians
from .lqr import LQRGain, check_weights
from .variables import INPUT_NAMES, INPUT_UNITS, OUTPUT_NAMES, OUTPUT_UNITS, STATE_NAMES, STATE_UNITS
from .parameters import PARAM_NAMES, PARAM_UNITS, authors_data, paper_box
from .planning import MotionPlan, cubic_blend
from .problem import STSProblem, paper_problem
from .reference import Reference, TabulatedReference, linearise
from .allocation import allocate
from .claims import Claim, headline_claims
from .plugin import description

__all__ = [
    "Claim",
    "INPUT_NAMES",
    "INPUT_UNITS",
    "LQRGain",
    "MotionPlan",
    "OUTPUT_NAMES",
    "OUTPUT_UNITS",
    "PARAM_NAMES",
    "PARAM_UNITS",
    "Reference",
    "STATE_NAMES",
    "STATE_UNITS",
    "STSClosedLoop",
    "STSProblem",
    "TabulatedReference",
    "allocate",
    "authors_data",
    "check_weights",
    "cubic_blend",
    "description",
    "f",
    "f_and_jacobians",
    "headline_claims",
    "linearise",
    "output_sensitivity",
    "paper_box",
    "paper_problem",
    "zeta",
    "zeta_and_jacobians",
]
