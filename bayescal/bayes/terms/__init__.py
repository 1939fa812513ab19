"""Sensor-model terms beyond the seed paper's model, one module each (a pluggable family).

Every term is a correction ``delta_k`` (raw nT) subtracted from the reading
before the calibration, ``b_k = U (x_k - O - sum_j delta_j,k)``; its
coefficients are parameters of the posterior like the offset and the matrix.
:data:`TERMS` maps a name to its :class:`~bayescal.bayes.terms.base.Term`;
:func:`applicable_terms` lists those a recording can support (a temperature
term needs a temperature column, an eddy-current term needs time stamps).
"""

from bayescal.bayes.terms.base import SensorData, Term
from bayescal.bayes.terms.drift import DRIFT
from bayescal.bayes.terms.eddy import EDDY
from bayescal.bayes.terms.nonlinearity import NONLINEARITY
from bayescal.bayes.terms.temperature import TEMPERATURE

__all__ = ["TERMS", "SensorData", "Term", "applicable_terms"]

#: Every term, by name.
TERMS = {t.name: t for t in (DRIFT, NONLINEARITY, TEMPERATURE, EDDY)}


def applicable_terms(data):
    """Names of the terms that ``data`` (a :class:`SensorData`) can support."""
    return [name for name, t in TERMS.items() if t.applicable(data)]
