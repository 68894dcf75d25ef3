"""Layer 5, tools over experiments and studies: the benchmark, the viewer and its traces,
the report, the risk landscape, the plugin scaffold, the plugin conformance checks and
the planner service of ``riskdr serve`` (:mod:`riskdr_core.tools.serve`).

Modules here may import every layer but the CLI.
"""
