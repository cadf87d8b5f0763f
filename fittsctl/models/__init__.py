"""The arm models: the interface every stage uses (``arm``), the Hill-type muscles they share (``muscles``),
one module per built-in model (``arm26``, ``arm26_activation``, ``arm3``), registered in
:data:`fittsctl.models.arm.MODEL_KINDS`, and the import of a biorbd model as a model folder (``biomod``; a model
folder itself, ``kind: casadi``, is read by :mod:`fittsctl.model_folder`, below the config that checks it).

A new model goes here: a module with its ``state_derivative`` and ``joint_points``, its config class in
:mod:`fittsctl.config` (its keys, its :class:`~fittsctl.kinematics.ModelLayout`, its posture for a hand position) and
a YAML in ``configs/``. May import ``config``, ``errors``, ``kinematics``, ``metrics`` and ``model_folder``; nothing above (no solver,
no run format).
"""
