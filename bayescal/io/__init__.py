"""File formats, one home each: recording CSV, array TOML, calibration JSON,
posterior netCDF, posterior draws, logger conversion, and the shared text helpers."""
