"""Push-T for riskdr: the ``pusht`` and ``pusht_floor`` task plugins and their samplers.

* :mod:`riskdr_pusht.task`: MuJoCo models (``pusht.xml``, ``pusht_floor.xml``), Table II
  costs, initial states.
* :mod:`riskdr_pusht.sampler`: Table III domain randomization (rules of the ``uniform`` sampler).
* :mod:`riskdr_pusht.geometry`: planar T geometry (pusher clearance, angle wrapping).

See ``docs/pusht.md``.
"""
