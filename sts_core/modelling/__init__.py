"""Systems from model files: a plain module of equations (states, parameters with their box, inputs,
outputs, x0 (numbers, or a function of the parameters), time; ``control`` (or ``nominal_input`` and ``lqr``:
the LQR designed by the tool), ``dynamics`` and ``output`` functions; design variables, requirements) traced
with sympy, its Jacobians and sensitivity maps derived exactly (a linear solve ``m.solve`` by implicit
differentiation), and kernels generated for the compiled integrator. No I/O here: reading the file and
keeping the kernels' source on disk are the workflow's."""

from .codegen import kernel_source
from .declarations import Declarations, DesignVariable, ModelError, Signal, declarations
from .equations import Equations, trace
from .lqr import design as design_lqr
from .system import SymbolicSystem, model_description

__all__ = ["Declarations", "DesignVariable", "Equations", "ModelError", "Signal", "SymbolicSystem", "declarations",
           "design_lqr", "kernel_source", "model_description", "trace", "traced"]


def traced(decl: Declarations) -> Equations:
    """The model's equations: its LQR designed first when it asks for one (``nominal_input`` and ``lqr``)."""
    return trace(design_lqr(decl) if decl.lqr is not None else decl)
