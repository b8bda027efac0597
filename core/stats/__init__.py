"""Statistics of least-squares adjustments that every solver shares: outlier tests and
reliability (:mod:`core.stats.snooping`), robust weights and the one reweighting loop
(:mod:`core.stats.robust`).
"""
