"""Push-T for riskdr: the ``pusht`` task plugin and the ``uniform`` / ``pusht`` samplers.

* :mod:`riskdr_pusht.task`: MuJoCo model (``pusht.xml``), Table II costs, initial states.
* :mod:`riskdr_pusht.sampler`: declarative uniform domain randomization (Table III rules).
* :mod:`riskdr_pusht.geometry`: planar T geometry (pusher clearance, angle wrapping).

See ``docs/pusht.md``.
"""
