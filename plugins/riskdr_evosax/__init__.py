"""evosax's evolution strategies as riskdr SPC algorithms (``pip install "riskdr[evosax]"``).

Entry points of group ``riskdr.spc``: ``cma_es``, ``sep_cma_es``, ``open_es``, ``snes``.
See :mod:`riskdr_evosax.strategies`.
"""

INSTALL_HINT = 'pip install "riskdr[evosax]"'
