"""Executing a plan: online MPC (``mpc``), the noisy arm it drives (``simulation``), the extended Kalman
filter that senses it (``estimation``) and what an execution records (``execution``).

A new estimator goes here beside ``estimation``. May import ``ocp``, ``models`` and the modules at the
top; never the run format or the analysis.
"""
