"""Analyses of trained runs and sweeps of runs.

The ablation sweep of paper Sec. 5.3 / App. E.5 (``csdream ablate``) is three modules, usable
from Python as well:

* :mod:`.sweep`: the grid (``expand_grid``, ``plan_sweep``), its validation, the ``sweep.yaml``
  manifest, and the state of each run folder (``run_state``);
* :mod:`.launch`: launchers that run each training as its own process (``LocalLauncher``);
* :mod:`.aggregate`: statistics across seeds and the report (``report(sweep_dir) -> dict``), drawn
  by :mod:`.plots`; its IQM, performance profiles and probabilities of improvement come from
  :mod:`.rl_statistics` (rliable).

Nothing is imported here, so importing one analysis module never pulls in the others.
"""
