"""A riskdr task from a MuJoCo model file and a declarative cost: the ``mjcf`` task plugin
(``riskdr.tasks``) and the ``mjcf`` sampler (``riskdr.samplers``, a generic randomization).

* :mod:`riskdr_mjcf.config`: the config (``[task.config]``): model, cost terms, errors,
  failure region, initial states;
* :mod:`riskdr_mjcf.model`: loading the MJCF file, its hash, name lookup;
* :mod:`riskdr_mjcf.kinematics`: frame poses and velocities from ``qpos`` / ``qvel``;
* :mod:`riskdr_mjcf.cost`: the cost term kinds;
* :mod:`riskdr_mjcf.errors`: errors, goal and failure regions;
* :mod:`riskdr_mjcf.initial`: initial states (ranges, contact rejection);
* :mod:`riskdr_mjcf.task`: the plugin; :mod:`riskdr_mjcf.sampler`: the default sampler.

See ``docs/tutorials/your-robot.md``.
"""
