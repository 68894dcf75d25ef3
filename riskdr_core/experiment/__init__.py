"""Layer 3, experiments: run configs and their validation (:mod:`.config`), study files
(:mod:`.study_file`), presets and grids (:mod:`.grid`), resolving a config once
(:mod:`.resolve`), building an episode from it (:mod:`.build`), one run into a results
directory, plots and rendering.

Modules here import only the base, ``riskdr_core.spc`` and ``riskdr_core.episode`` layers.
"""
