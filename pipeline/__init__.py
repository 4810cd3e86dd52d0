"""The data half: TLC trips -> the calibrated demand model (stages download, clean, zones, fit, demand).

Never imports :mod:`sim` or :mod:`reports`; it writes the demand model through
:mod:`common.contracts.demand_model`.
"""
