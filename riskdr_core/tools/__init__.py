"""Layer 5, tools over experiments and studies: the benchmark, the viewer and its traces,
the report, the risk landscape, the plugin scaffold and the plugin conformance checks.

Modules here may import every layer but the CLI.
"""
