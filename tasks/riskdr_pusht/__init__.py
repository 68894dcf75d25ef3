"""Push-T for riskdr: the ``pusht`` task plugin and the ``pusht`` sampler.

* :mod:`riskdr_pusht.task`: MuJoCo model (``pusht.xml``), Table II costs, initial states.
* :mod:`riskdr_pusht.sampler`: Table III domain randomization (rules of the ``uniform`` sampler).
* :mod:`riskdr_pusht.geometry`: planar T geometry (pusher clearance, angle wrapping).

See ``docs/pusht.md``.
"""
