"""Reproduction of the paper's experiments (installed as ``supply_env.baselines``).

* `supply_env.baselines.experiments` -- one trial = one simulation, run in parallel with a
  progress bar; summaries (median, quartiles, paired win fraction) and the hardware claim check.
* `supply_env.baselines.figures` -- the box plots, cost curves and configuration figures.
* `supply_env.baselines.reproduce` -- the command line: ``supply-env reproduce --help``.
"""
