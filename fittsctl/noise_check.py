"""The ``check-noise`` stage: Monte Carlo test of the first-order covariance propagation of a plan.

N open-loop executions of the planned activations on the noisy arm, with the discrete noise model
the propagation linearizes (start state drawn from P_0, one sample ``w ~ N(0, sigma_m^2 / dt)`` per
interval held over it, the implicit trapezoid), vectorized over the samples by a CasADi ``map``.
Their point-by-point mean and covariance are compared with the stored propagation, and stored as the
``/check_noise`` group of the run's ``result.h5`` (rewritten atomically).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fittsctl.errors import RunFormatError
from fittsctl.kinematics import N_HAND_AXES, N_STATES
from fittsctl.model import ArmModel, HandTrajectory
from fittsctl.simulation import ArmSimulator, sample_motor_noise
from fittsctl.storage import RESULT_FILE, load_run, write_check_noise


@dataclass(frozen=True)
class NoiseCheck:
    """Empirical against propagated statistics of one plan."""

    samples: int
    seed: int
    empirical_state_mean: np.ndarray
    """(K, 4)."""
    empirical_state_covariance: np.ndarray
    """(K, 4, 4)."""
    empirical_hand_mean: np.ndarray
    """(K, 2), m."""
    empirical_hand_covariance: np.ndarray
    """(K, 2, 2), m^2."""
    end_points: np.ndarray
    """(samples, 2): every execution's final hand position, m."""
    predicted_hand_covariance: np.ndarray
    """(K, 2, 2) from the run's propagated covariance."""
    predicted_state_covariance: np.ndarray
    target: np.ndarray
    radius: float

    @property
    def predicted_endpoint_std(self) -> np.ndarray:
        return np.sqrt(np.diag(self.predicted_hand_covariance[-1]))

    @property
    def empirical_endpoint_std(self) -> np.ndarray:
        return np.sqrt(np.diag(self.empirical_hand_covariance[-1]))

    @property
    def relative_error(self) -> np.ndarray:
        """(empirical - predicted) / predicted end-point std, per axis."""
        return self.empirical_endpoint_std / self.predicted_endpoint_std - 1

    @property
    def inside_target_fraction(self) -> float:
        """Share of end points inside the target circle (a per-axis 95 % bound is not a 95 % circle)."""
        return float(np.mean(np.linalg.norm(self.end_points - self.target, axis=1) < self.radius))

    @property
    def max_state_std_relative_error(self) -> float:
        """Largest |empirical / predicted - 1| of the state std over points 1..K-1 and the four states."""
        predicted = np.sqrt(np.diagonal(self.predicted_state_covariance, axis1=1, axis2=2))[1:]
        empirical = np.sqrt(np.diagonal(self.empirical_state_covariance, axis1=1, axis2=2))[1:]
        return float(np.max(np.abs(empirical / predicted - 1)))

    def summary(self) -> dict:
        return {
            "samples": self.samples,
            "seed": self.seed,
            "predicted_endpoint_std": self.predicted_endpoint_std.tolist(),
            "empirical_endpoint_std": self.empirical_endpoint_std.tolist(),
            "relative_error": self.relative_error.tolist(),
            "inside_target_fraction": self.inside_target_fraction,
            "max_state_std_relative_error": self.max_state_std_relative_error,
            "radius": self.radius,
        }


def check_noise(run_folder: Path, samples: int = 1000, seed: int = 0) -> NoiseCheck:
    """Run the Monte Carlo check of the plan in ``run_folder`` (nothing is written)."""
    run = load_run(run_folder)
    if run.mode != "plan":
        raise RunFormatError(f"{run.path}: check-noise takes a plan run (this one is mode '{run.mode}')")
    if run.trajectory.covariance is None:
        raise RunFormatError(f"{run.path}: no propagated covariance to check")
    model = ArmModel.build(run.config.model)
    trajectory = run.trajectory
    points = len(trajectory.time)
    dt = float(trajectory.time[-1]) / (points - 1)
    rng = np.random.default_rng(seed)
    starts = rng.multivariate_normal(np.asarray(run.task["start_state"]), np.asarray(run.task["initial_covariance"]), size=samples)
    noise = sample_motor_noise(rng, run.config.motor_noise_std, dt, (samples, points - 1))
    states = ArmSimulator(model).rollout(starts, trajectory.activation, noise, dt)

    hand_of_all = model.hand_position.map(samples * points)
    hands = np.array(hand_of_all(states.reshape(-1, N_STATES).T)).T.reshape(samples, points, N_HAND_AXES)
    predicted = HandTrajectory.of(model, trajectory.state, trajectory.covariance).position_covariance
    return NoiseCheck(
        samples=samples,
        seed=seed,
        empirical_state_mean=states.mean(axis=0),
        empirical_state_covariance=_covariances(states),
        empirical_hand_mean=hands.mean(axis=0),
        empirical_hand_covariance=_covariances(hands),
        end_points=hands[:, -1],
        predicted_hand_covariance=predicted,
        predicted_state_covariance=trajectory.covariance,
        target=np.asarray(run.config.target, dtype=float),
        radius=run.config.radius,
    )


def _covariances(values: np.ndarray) -> np.ndarray:
    """Sample covariance per point of ``values`` (samples, K, d) -> (K, d, d)."""
    centred = values - values.mean(axis=0)
    return np.einsum("skd,ske->kde", centred, centred) / (values.shape[0] - 1)


def store_noise_check(run_folder: Path, check: NoiseCheck) -> None:
    """Write ``check`` as the ``/check_noise`` group of the run's ``result.h5`` (replacing an earlier one)."""
    write_check_noise(
        run_folder / RESULT_FILE, check.summary(), check.empirical_state_mean, check.empirical_state_covariance,
        check.empirical_hand_mean, check.empirical_hand_covariance, check.end_points,
    )
