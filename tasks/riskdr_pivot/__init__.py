"""Pivot for riskdr: the ``pivot`` task plugin and its ``pivot`` sampler.

* :mod:`riskdr_pivot.task`: MuJoCo model (``pivot.xml``), costs, initial states.
* :mod:`riskdr_pivot.sampler`: domain randomization (a configuration of ``uniform``).

Presets ``pivot-quick`` (CPU) and ``pivot`` (GPU) ship as this package's ``*.toml`` files.
See ``docs/tasks/pivot.md``.
"""
