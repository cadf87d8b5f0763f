"""The optimal control problem and its solution: one offline stochastic plan.

The trapezoid rule (``trapezoid``), the covariance propagation (``covariance``), the shared NLP
(``transcription``), the plan formulations (``formulations/``, one module each), the NLP's derivatives one
interval at a time (``structure``) and their compiled code (``compilation``), the reaching problem with IPOPT
(``problem``), multi-start planning (``multi_start``) and the plan of a task in memory (``plan``). May import
``models`` and the modules at the top; never the run format, MPC or the analysis.
"""
