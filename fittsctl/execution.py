"""What one executed reach recorded: the data that the MPC loop fills, storage writes and analyses read."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from fittsctl.transcription import PlanSolution

if TYPE_CHECKING:
    from fittsctl.planning import MultiStartPlan


@dataclass(frozen=True)
class PlanRecord:
    """One solve of the MPC loop."""

    start_time_s: float
    """Simulation time at which the plan starts (s)."""
    solution: PlanSolution
    executed_intervals: int
    """How many of its intervals were executed (0 for a failed replan)."""


@dataclass(frozen=True)
class Execution:
    """One noisy MPC reach: the executed trajectory and every plan solved on the way."""

    time: np.ndarray
    """(K,), s."""
    state: np.ndarray
    """(K, 4): rad, rad/s."""
    activation: np.ndarray
    """(K, 6): the planned activations at the executed points (the muscles received ``u + u w``)."""
    noise: np.ndarray
    """(K - 1, 6): the motor noise sample ``w`` applied over each executed interval."""
    plans: list[PlanRecord]
    reached: bool
    status: str
    starts: MultiStartPlan | None = None
    """The first plan's random starts (``planning.starts > 1``), the first plan being the selected one."""

    @property
    def duration(self) -> float:
        """Executed movement duration until the stop (s)."""
        return float(self.time[-1])

    @property
    def replans(self) -> int:
        """Plans solved after the first."""
        return len(self.plans) - 1

    @property
    def failed_replans(self) -> int:
        return sum(not record.solution.success for record in self.plans[1:])
