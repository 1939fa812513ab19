"""PDF output.

Page layout, plots, the calibration report, the acceptance certificate and the
comparison of two builds.
"""
