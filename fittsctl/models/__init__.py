"""The arm: its dynamics, hand position and hand velocity as CasADi functions (``arm``).

A new model goes here, one module per model. May import ``config``, ``errors``, ``kinematics`` and
``metrics``; nothing above (no solver, no run format).
"""
