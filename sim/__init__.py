"""The ridehailing simulator (paper Section 3), its policies, the Gymnasium env and the simulator stages.

Importing :mod:`sim` does nothing: the data stages never need it, and a module that compiles
kernels imports numba through :mod:`sim.jit`, which points numba's on-disk cache at the right
directory first. The Gymnasium environment ``sim/Rebalance-v0`` is registered by :mod:`sim.env`.
"""
