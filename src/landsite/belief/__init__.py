"""Belief math: Beta priors, Beta-Binomial and GBD posteriors as Beta mixtures, the belief grid."""

from landsite.belief.belief_grid import BeliefGrid
from landsite.belief.beta import exceedance
from landsite.belief.mixture import BetaMixture, posterior

__all__ = ["BeliefGrid", "BetaMixture", "exceedance", "posterior"]
