"""The ``ray`` executor: a study's compile groups and cells as tasks of Ray actors.

``riskdr study CONFIG --executor ray [--ray-address ADDR]``; see ``docs/scale-out.md``.
Needs Ray (``pip install "riskdr[ray]"``); this package imports it only when the executor
is built.
"""
