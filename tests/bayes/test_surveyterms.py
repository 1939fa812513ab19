"""Terms evaluated under the calibration's stored normalisation (bayescal.bayes.surveyterms)."""

import json

import numpy as np
import pytest

from bayescal.bayes.surveyterms import survey_terms
from bayescal.bayes.terms import TERMS, SensorData
from bayescal.bayes.terms.eddy import time_derivative
from bayescal.errors import InputError


def _data(n=500, seed=0):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.05, 0.15, n))            # uneven time steps
    x = np.cumsum(rng.normal(scale=300.0, size=(n, 3)), axis=0) + np.array([2e4, -1e4, 4e4])
    T = 20.0 + np.cumsum(rng.normal(scale=0.05, size=n))
    return SensorData(x=x, t=t, F=np.full(n, 5e4), temperature=T)


@pytest.mark.parametrize("name", sorted(TERMS))
def test_stored_constants_give_the_calibrations_features_exactly(name):
    """features(data) == features_at(data, constants read back from JSON), bit for bit."""
    data = _data()
    k = json.loads(json.dumps(TERMS[name].constants(data)))
    assert np.array_equal(TERMS[name].features(data), TERMS[name].features_at(data, k))


def test_fixed_normalisation_differs_from_the_surveys_own():
    """On other data the stored constants matter: the survey's own normalisation is not them."""
    cal, survey = _data(seed=0), _data(n=300, seed=1)
    survey.x = 0.5 * survey.x                           # another range of readings
    for name in ("nonlinearity", "temperature", "drift"):
        k = TERMS[name].constants(cal)
        assert not np.allclose(TERMS[name].features_at(survey, k), TERMS[name].features(survey))


def test_time_derivative_is_numpys_gradient_and_local():
    data = _data(n=400, seed=3)
    d = time_derivative(data.x, data.t)
    np.testing.assert_allclose(d, np.gradient(data.x, data.t, axis=0), rtol=1e-12, atol=1e-9)
    # an epoch's derivative depends on its neighbours alone: a piece with one epoch either
    # side gives the same numbers, bit for bit
    for lo, hi in ((0, 57), (57, 200), (200, 400)):
        a, b = max(lo - 1, 0), min(hi + 1, 400)
        piece = time_derivative(data.x[a:b], data.t[a:b])[lo - a:lo - a + hi - lo]
        assert np.array_equal(piece, d[lo:hi])


def _diag(consts=True, model="nonlinearity", column=None):
    data = _data()
    coef = {f"{t}.{lab}": {"mean": 0.01, "sd": 0.001} for t in model.split("+")
            for lab in TERMS[t].labels}
    info = {"chosen": model, "coefficients": coef}
    if consts:
        info["term_constants"] = {t: TERMS[t].constants(data) for t in model.split("+")}
    if column:
        info["temperature_column"] = column
    return {"chosen_model": model, "model_selection": {"s1": info}}


def test_policies_and_an_old_calibration():
    st = survey_terms(_diag(model="nonlinearity+drift+eddy"), ["s1"], ["t", "s1_x"])
    assert [t[0] for t in st.sensors[0].terms] == ["nonlinearity", "eddy"] and st.eddy
    assert any("drift not extrapolated" in n for n in st.notes) and not st.warnings
    old = survey_terms(_diag(consts=False, model="nonlinearity+eddy"), ["s1"], ["t"])
    assert [t[0] for t in old.sensors[0].terms] == ["eddy"]      # needs no normalisation
    assert any("NOT applied" in w and "predates" in w for w in old.warnings)
    assert survey_terms({"chosen_model": "base"}, ["s1"], ["t"]) is None


def test_temperature_needs_the_column():
    d = _diag(model="temperature", column="temp_C")
    assert survey_terms(d, ["s1"], ["t", "temp_C"]).sensors[0].temperature_column == "temp_C"
    st = survey_terms(d, ["s1"], ["t"])
    assert not st.sensors and "no temp_C column" in st.warnings[0]


def test_a_malformed_normalisation_is_refused():
    d = _diag()
    d["model_selection"]["s1"]["term_constants"]["nonlinearity"]["centre"] = [1.0, "x"]
    with pytest.raises(InputError, match=r"term_constants\.nonlinearity\.centre"):
        survey_terms(d, ["s1"], ["t"])


def test_correction_variance_follows_the_coefficient_sds():
    data = _data(n=50)
    st = survey_terms(_diag(), ["s1"], ["t"])
    delta, var = st.correction(data.x[:, None], data.t, {})
    f = TERMS["nonlinearity"].features_at(data, st.sensors[0].terms[0][3])
    np.testing.assert_allclose(delta[:, 0], 0.01 * f.sum(axis=1), rtol=1e-12)
    np.testing.assert_allclose(var[:, 0], 1e-6 * (f**2).sum(axis=1), rtol=1e-12)
