"""Cube rotation for riskdr: the ``cube_rotate`` task plugin and its ``cube_rotate`` sampler.

* :mod:`riskdr_cube_rotate.task`: MuJoCo model (``cube_rotate.xml``), costs, initial states.
* :mod:`riskdr_cube_rotate.sampler`: domain randomization (a configuration of ``uniform``).

Presets ``cube_rotate-quick`` (CPU) and ``cube_rotate`` (GPU) ship as this package's
``*.toml`` files. See ``docs/tasks/cube_rotate.md``.
"""
