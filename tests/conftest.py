"""Shared fixtures: the shipped configs, one arm model and one plan NLP per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

from fittsctl.config import TaskConfig, load_task
from fittsctl.model import ArmModel
from fittsctl.ocp import ReachingProblem
from fittsctl.plan import problem_for

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="session")
def reach_task() -> TaskConfig:
    return load_task(CONFIGS / "reach.yaml")


@pytest.fixture(scope="session")
def arm(reach_task: TaskConfig) -> ArmModel:
    return ArmModel.build(reach_task.model)


@pytest.fixture(scope="session")
def problem(reach_task: TaskConfig) -> ReachingProblem:
    return problem_for(reach_task)
