"""One damped Gauss–Newton (Levenberg–Marquardt) step, :func:`damped_step` (the fit's solver takes
it), and the camera refinement for fixed model points that repeats it, :func:`refine_camera`, with
its stopping rule (:class:`StoppingRule`) and linear solve as parameters.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any, TypeVar

import numpy as np

from candidefit.errors import InputError

__all__ = ["StoppingRule", "damped_step", "refine_camera"]

_T = TypeVar("_T")
_C = TypeVar("_C")


@dataclass(frozen=True)
class StoppingRule:
    """When :func:`refine_camera` stops: at most ``max_steps`` linearisations, ``max_tries`` damped
    solves each; it ends after an accepted step lowering the cost by at most ``rtol`` of it."""

    max_steps: int
    max_tries: int
    rtol: float = 0.0


def damped_step(solve: Callable[[float], np.ndarray], trial: Callable[[np.ndarray], _T | None], mu: float,
                max_tries: int = 8, mu_min: float = 1e-9) -> tuple[_T | None, float]:
    """One Levenberg–Marquardt step: ``δ = solve(μ)`` (the damped normal equations of the current
    linearisation), taken if ``trial(δ)`` (the state after the step, None when it does not lower
    the cost) is not None; otherwise ``μ`` grows tenfold and the step is solved again (up to
    ``max_tries`` times); after an accepted step ``μ`` shrinks tenfold (not below ``mu_min``).
    Returns ``(state or None, μ)``."""
    for _ in range(max_tries):
        state = trial(solve(mu))
        if state is not None:
            return state, max(mu * 0.1, mu_min)
        mu *= 10.0
    return None, mu


def refine_camera(camera: _C, X: Any, x: Any, rule: StoppingRule,
                  solve: Callable[[np.ndarray, np.ndarray, float], np.ndarray]) -> _C:
    """The camera minimising ``Σ ‖P(X_i) − x_i‖²`` over its parameters for fixed points X (N, 3)
    seen at x (N, 2) (the landmark term of Eq. 10), by damped Gauss–Newton steps
    (:func:`damped_step`, ``solve(H, g, μ) -> δ``) from ``camera`` under ``rule``; each step is
    taken only if it strictly lowers ``|r|²`` (a step leaving the valid parameters is rejected), in
    the camera's ``step_basis`` for x (so that the result does not depend on x's position and size).
    Returns a camera of the same class, ``camera`` itself when no step lowered the error."""
    x = np.asarray(x, dtype=float)
    cam: Any = camera
    mu = 1e-3  # the first damping, relative to diag JᵀJ
    centre = x.mean(axis=0)
    L = cam.step_basis(centre, float(np.sqrt(np.mean(np.sum((x - centre) ** 2, axis=1)))))
    d = cam.project(X) - x
    for _ in range(rule.max_steps):
        r = d.ravel()
        J = cam.jacobian_params(X).reshape(r.size, -1)
        if L is not None:
            J = J @ L
        cost = float(r @ r)
        H, g = J.T @ J, J.T @ r

        def trial(delta: np.ndarray, cam=cam, cost=cost):
            try:
                new = cam.stepped(delta if L is None else L @ delta)
            except InputError:
                return None
            d_new = new.project(X) - x
            c = float(np.einsum("ij,ij->", d_new, d_new))
            return (new, c, d_new) if c < cost else None

        state, mu = damped_step(partial(solve, H, g), trial, mu, rule.max_tries)
        if state is None:
            break
        cam, c_new, d = state
        if cost - c_new <= rule.rtol * cost:
            break
    return cam
