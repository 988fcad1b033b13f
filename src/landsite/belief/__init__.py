"""Belief math: Beta priors, Beta-Binomial and GBD posteriors as Beta mixtures, the belief grid."""
