"""The Bayesian engine.

The array model and its likelihood, priors, the sampler, and
:func:`~bayescal.bayes.engine.sample_posterior`, which the pipeline calls.
"""
