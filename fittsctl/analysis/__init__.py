"""Stages that read run folders and measure them: the Fitts analysis (``fitting``), runs and sweeps as
xarray datasets (``dataset``), the Monte Carlo check of the covariance (``noise_check``), what ``show``
reports (``overview``) and what ``model check`` reports of a model (``model_check``).

A new analysis goes here beside ``fitting``, reading runs through ``runs.storage`` and taking shared
measures from ``metrics``. May import ``runs``, ``control``, ``ocp``, ``models`` and the modules at the
top; never the reports or the CLI.
"""
