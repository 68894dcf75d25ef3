"""Cart-pole balancing for riskdr: a third-party task plugin and its domain sampler.

* :mod:`riskdr_cartpole.task`: the MuJoCo model (``cartpole.xml``), costs, initial states;
* :mod:`riskdr_cartpole.sampler`: the domain randomization, written as rules of riskdr's
  generic ``uniform`` sampler.
"""
