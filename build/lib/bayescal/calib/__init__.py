"""The calibration numerics, pure functions of arrays.

Geometry, the ellipsoid fit, misalignment, coverage, the gradient tensor,
propagation of draws, IGRF, the seed paper's two-stage method, and the result
object.
"""
