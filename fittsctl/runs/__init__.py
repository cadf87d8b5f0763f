"""Run folders: the run format written and read (``storage``), atomic outputs and manifests (``outputs``),
what made a file (``provenance``), the ``plan`` and ``mpc`` stages into folders (``stages``), sweeps with
their trials, claims, worker processes and progress (``sweep``, ``trials``, ``claims``, ``workers``,
``progress``).

May import ``control``, ``ocp``, ``models`` and the modules at the top; never the analysis or the reports.
"""
