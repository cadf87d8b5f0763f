"""Plan formulations: how a plan treats the motor noise, each a :class:`~fittsctl.ocp.transcription.Formulation`.

A new one is a module here with a subclass, registered in
:data:`FORMULATIONS`; the transcription, the solver and the open-loop plan stay as they are.
"""

from __future__ import annotations

from fittsctl.ocp.formulations.feedback import FeedbackFormulation
from fittsctl.ocp.formulations.open_loop import OpenLoopFormulation

FORMULATIONS = {OpenLoopFormulation.name: OpenLoopFormulation, FeedbackFormulation.name: FeedbackFormulation}

__all__ = ["FORMULATIONS", "FeedbackFormulation", "OpenLoopFormulation"]
