"""The bottom layer every package shares: errors, atomic I/O, paths, params mechanics, the demand-model contract.

It imports nothing first-party outside itself. ``pipeline`` (TLC trips to a demand
model) and ``sim`` (demand model to policies to metrics) meet only at
:mod:`common.contracts.demand_model`.
"""
