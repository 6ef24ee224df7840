"""sts_core — pure numerics of sts-reach: the three-link STS model, planning, allocation, LQR, the
closed loop and batched sensitivity integration. NumPy in, NumPy out; no I/O, no Dask."""

from .closed_loop import STSClosedLoop
from .com import output_sensitivity, zeta, zeta_and_jacobians
from .dynamics import f, f_and_jacobians
from .lqr import LQRGain, check_weights, linearise
from .model import INPUT_NAMES, INPUT_UNITS, OUTPUT_NAMES, OUTPUT_UNITS, STATE_NAMES, STATE_UNITS
from .parameters import PARAM_NAMES, PARAM_UNITS, ParameterBox, authors_data, latin_hypercube, paper_box
from .planning import MotionPlan, cubic_blend
from .problem import STSProblem, paper_problem
from .reference import Reference, TabulatedReference
from .sensitivity import Solution, Status, integrate
from .system import ParametricSystem
from .allocation import allocate

__all__ = [
    "INPUT_NAMES", "INPUT_UNITS", "LQRGain", "MotionPlan", "OUTPUT_NAMES", "OUTPUT_UNITS", "PARAM_NAMES",
    "PARAM_UNITS", "ParameterBox", "ParametricSystem", "Reference", "STATE_NAMES", "STATE_UNITS",
    "STSClosedLoop", "STSProblem", "Solution", "Status", "TabulatedReference", "allocate", "authors_data",
    "check_weights", "cubic_blend", "f", "f_and_jacobians", "integrate", "latin_hypercube", "linearise",
    "output_sensitivity", "paper_box", "paper_problem", "zeta", "zeta_and_jacobians",
]
