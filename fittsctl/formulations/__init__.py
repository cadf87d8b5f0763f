"""Plan formulations: how a plan treats the motor noise, each a :class:`~fittsctl.transcription.Formulation`.

A new one (the feedback plan of MODEL.md, say) is a module here with a subclass, registered in
:data:`FORMULATIONS`; the transcription, the solver and the open-loop plan stay as they are.
"""

from __future__ import annotations

from fittsctl.formulations.open_loop import OpenLoopFormulation

FORMULATIONS = {OpenLoopFormulation.name: OpenLoopFormulation}

__all__ = ["FORMULATIONS", "OpenLoopFormulation"]
