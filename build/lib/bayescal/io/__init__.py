"""File formats, one home each.

Recording CSV, array TOML, calibration JSON, posterior netCDF, posterior draws,
the acceptance spec, logger conversion, and the shared text helpers.
"""
