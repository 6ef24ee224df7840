"""What the reachability engine needs of a system: a parametric closed loop ẋ = φ(t, x, p) with its
Jacobians (`eq:system generic`), from one initial state x0. The STS model is its first user."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class ParametricSystem(Protocol):
    """ẋ = φ(t, x, p), x(t0) = x0, with exact Jacobians ∂φ/∂x and ∂φ/∂p.

    ``schedule(t)`` returns the time-dependent data of φ (reference, gains…) at an array of times,
    each array with the time axes in front; the integrator evaluates it once for all stage times of
    a step and hands one time slice to ``rhs``/``rhs_and_jacobians``. Batched: x (n, n_x), p (n, n_p).
    A system may also offer ``sensitivity_rhs(sched, Y, p)``, the fused right-hand side of
    [x; vec(S)] (S row-major), which the integrator then uses instead of the Jacobians, and
    ``initial_state(p)`` → (x0 (n, n_x), ∂x0/∂p (n, n_x, n_p)), an initial state that depends on the
    parameters (then S(t0) = ∂x0/∂p; ``x0`` is its value at the nominal parameters).
    """

    x0: np.ndarray
    n_x: int
    n_p: int

    def schedule(self, t: np.ndarray) -> tuple[np.ndarray, ...]: ...

    def rhs(self, sched: tuple[np.ndarray, ...], x: np.ndarray, p: np.ndarray) -> np.ndarray: ...

    def rhs_and_jacobians(self, sched: tuple[np.ndarray, ...], x: np.ndarray, p: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...
