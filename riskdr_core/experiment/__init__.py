"""Layer 3, experiments: run configs and their validation, study files and grids, building
an episode from a config, one run into a results directory, plots and rendering.

Modules here import only the base, ``riskdr_core.spc`` and ``riskdr_core.episode`` layers.
"""
