"""PPO for the rebalancing SMDP (paper Section 4): the settings of a run (:mod:`~sim.ppo.settings`), the
jobs of the stages that train (:mod:`~sim.ppo.jobs`), the agent (:mod:`~sim.ppo.agent`), the algorithm
(:mod:`~sim.ppo.algorithm`), its validation against MaxWeight (:mod:`~sim.ppo.validation`) and its files
(:mod:`~sim.ppo.checkpoint`). The stages are :mod:`sim.train` and :mod:`sim.sweep`; the trained policy is
:mod:`sim.policies.ppo`.
"""
