"""Executing activations on the noisy arm.

By default one interval is the implicit trapezoid of MODEL.md with the motor noise sample ``w`` held
over it:

    x_next = x + dt/2 (f(x, u, w) + f(x_next, u_next, w)),

solved for ``x_next`` by Newton's method. This is exactly the discrete noise model that the covariance
propagation linearizes, so Monte Carlo over this simulator tests the propagation directly. The
alternative ``rk4`` integrates the same interval by explicit RK4 with :data:`RK4_SUBSTEPS` substeps,
the activation linear from ``u`` to ``u_next`` and ``w`` held.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from fittsctl import trapezoid
from fittsctl.kinematics import N_MUSCLES, N_STATES
from fittsctl.model import ArmModel

NEWTON_TOLERANCE = 1e-12
RK4_SUBSTEPS = 10


def sample_motor_noise(rng: np.random.Generator, motor_noise_std: float, dt: float, shape: tuple[int, ...]) -> np.ndarray:
    """Discrete motor noise samples ``w ~ N(0, sigma_m^2 / dt)`` of shape ``shape + (6,)``."""
    return rng.normal(0.0, motor_noise_std / np.sqrt(dt), size=(*shape, N_MUSCLES))


def _trapezoid_step(model: ArmModel, x, u, u_next, w, dt):
    x_next = ca.SX.sym("x_next", N_STATES)
    residual = trapezoid.defect(x, x_next, model.dynamics(x, u, w), model.dynamics(x_next, u_next, w), dt)
    inputs = ca.vertcat(x, u, u_next, w, dt)
    implicit = ca.Function("trapezoid_residual", [x_next, inputs], [residual])
    newton = ca.rootfinder(
        "trapezoid_newton", "newton", implicit, {"abstol": NEWTON_TOLERANCE, "max_iter": 50, "error_on_fail": True}
    )
    return newton(x + dt * model.dynamics(x, u, w), inputs)


def _rk4_step(model: ArmModel, x, u, u_next, w, dt):
    def rate(state, fraction):
        return model.dynamics(state, u + fraction * (u_next - u), w)

    h = dt / RK4_SUBSTEPS
    state = x
    for k in range(RK4_SUBSTEPS):
        start, middle, end = k / RK4_SUBSTEPS, (k + 0.5) / RK4_SUBSTEPS, (k + 1) / RK4_SUBSTEPS
        k1 = rate(state, start)
        k2 = rate(state + h / 2 * k1, middle)
        k3 = rate(state + h / 2 * k2, middle)
        k4 = rate(state + h * k3, end)
        state = state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return state


INTEGRATORS = {"trapezoid": _trapezoid_step, "rk4": _rk4_step}


class ArmSimulator:
    """Steps of the noisy arm; built once, vectorized over samples by ``map``."""

    def __init__(self, model: ArmModel, integrator: str = "trapezoid"):
        self.model, self.integrator = model, integrator
        x, u, u_next = ca.SX.sym("x", N_STATES), ca.SX.sym("u", N_MUSCLES), ca.SX.sym("u_next", N_MUSCLES)
        w, dt = ca.SX.sym("w", N_MUSCLES), ca.SX.sym("dt")
        self._step = ca.Function(
            f"{integrator}_step",
            [x, u, u_next, w, dt],
            [INTEGRATORS[integrator](model, x, u, u_next, w, dt)],
            ["x", "u", "u_next", "w", "dt"],
            ["x_next"],
        )
        self._mapped: dict[int, ca.Function] = {}

    def step(self, state: np.ndarray, activation: np.ndarray, next_activation: np.ndarray, noise: np.ndarray, dt: float) -> np.ndarray:
        """One interval from ``state`` (4,) under ``activation`` -> ``next_activation`` and noise ``noise`` (6,)."""
        return np.array(self._step(state, activation, next_activation, noise, dt)).ravel()

    def rollout(self, initial_states: np.ndarray, activation: np.ndarray, noise: np.ndarray, dt: float) -> np.ndarray:
        """Open-loop executions of one activation sequence for many samples at once.

        ``initial_states`` (S, 4), ``activation`` (K, 6), ``noise`` (S, K - 1, 6) -> states (S, K, 4).
        """
        samples, points = initial_states.shape[0], activation.shape[0]
        if samples not in self._mapped:
            self._mapped[samples] = self._step.map(samples)
        mapped = self._mapped[samples]
        states = np.empty((samples, points, N_STATES))
        states[:, 0] = initial_states
        for i in range(points - 1):
            states[:, i + 1] = np.array(
                mapped(states[:, i].T, activation[i], activation[i + 1], noise[:, i].T, dt)
            ).T
        return states
