"""The tests of a declared probability (landsite.experiments.stats) against brute force and known
answers, and the summary section that reports them."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from landsite.config import load_config
from landsite.errors import InputError
from landsite.experiments.montecarlo import Plan
from landsite.experiments.stats import declared_risk_test, poisson_binomial_pmf, spiegelhalter
from landsite.experiments.summary import COLUMNS, honesty, summary_markdown


def brute_pmf(ps) -> np.ndarray:
    """Pr(K = k) by enumerating every outcome of the trials."""
    out = np.zeros(len(ps) + 1)
    for ys in itertools.product((0, 1), repeat=len(ps)):
        out[sum(ys)] += math.prod(p if y else 1 - p for p, y in zip(ps, ys, strict=True))
    return out


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=0, max_size=9))
def test_the_poisson_binomial_is_the_enumerated_distribution(ps):
    assert np.allclose(poisson_binomial_pmf(ps), brute_pmf(ps), rtol=0, atol=1e-12)


def test_equal_risks_give_the_binomial_and_bad_risks_are_named():
    assert np.allclose(poisson_binomial_pmf(np.full(300, 0.007)), stats.binom.pmf(np.arange(301), 300, 0.007))
    with pytest.raises(InputError, match="event probabilities must be in \\[0, 1\\], got 1.5"):
        poisson_binomial_pmf([0.1, 1.5])
    with pytest.raises(InputError, match="got nan"):
        declared_risk_test([np.nan], [False])
    with pytest.raises(InputError, match="2 declared risks but 1 outcomes"):
        declared_risk_test([0.01, 0.01], [False])


def test_the_risk_test_rejects_declarations_riskier_than_declared_and_states_its_power():
    # GIVEN 300 declarations at a declared risk of 0.7%
    r = np.full(300, 0.007)
    none = declared_risk_test(r, np.zeros(300, bool))
    # THEN none unsafe is no evidence against them; the test rejects from the count whose binomial
    # tail is first <= 5%, and its power is that tail under 2x and 3x the risk
    tail = stats.binom.sf(np.arange(301) - 1, 300, 0.007)  # Pr(K >= k)
    k = int(np.argmax(tail <= 0.05))
    assert (none.p_value, none.unsafe, none.critical, none.rejected) == (1.0, 0, k, False) and k == 6
    for m in (2.0, 3.0):
        assert none.power[m] == pytest.approx(stats.binom.sf(k - 1, 300, 0.007 * m))
    assert none.power[2.0] < 0.3 < 0.5 < none.power[3.0]  # 300 declarations tell little at 2x
    # six unsafe touchdowns are: p = Pr(K >= 6), below 5%
    six = declared_risk_test(r, np.arange(300) < 6)
    assert six.p_value == pytest.approx(tail[6]) and six.rejected
    # with mixed declared risks the p value is the enumerated tail
    mixed = [0.3, 0.1, 0.05, 0.2, 0.01]
    t = declared_risk_test(mixed, [True, False, True, False, False])
    assert t.p_value == pytest.approx(brute_pmf(mixed)[2:].sum()) and t.mean_risk == pytest.approx(0.132)


def test_spiegelhalter_is_its_formula_with_a_seeded_p_and_finds_understated_risks():
    r = np.array([0.1, 0.2, 0.05, 0.3])
    y = np.array([1, 0, 0, 1], bool)
    s = spiegelhalter(r, y)
    w = 1 - 2 * r
    assert s.z == pytest.approx(np.sum((y - r) * w) / math.sqrt(np.sum(w * w * r * (1 - r))))
    assert spiegelhalter(r, y) == s  # the same draws
    # GIVEN 2,000 declarations whose true risk is 3x the declared 1%: Z is large, p small
    rng = np.random.default_rng(4)
    risks = np.full(2000, 0.01)
    bad = spiegelhalter(risks, rng.random(2000) < 0.03, draws=4000)
    assert bad.z > 5 and bad.p_value < 0.001 and bad.power[3.0] > 0.99
    # AND drawn from the declared risks themselves, it rejects about 5% of the time (once in 20;
    # six or more would happen 3 times in 10,000)
    risks = risks[:1000]
    rejections = [spiegelhalter(risks, rng.random(1000) < 0.01, draws=2000, multipliers=()).p_value <= 0.05
                  for _ in range(20)]
    assert sum(rejections) <= 5
    # no declaration: nothing to test
    empty = spiegelhalter([], [])
    assert empty.declarations == 0 and math.isnan(empty.z)


def _row(strategy, seed, safe, score, clear=None, cells_safe=9):
    return {**dict.fromkeys(COLUMNS), "strategy": strategy, "seed": seed, "sensor": "oracle",
            "outcome": "landed", "touchdown_safe": safe, "site_truly_safe": safe, "declared_score": score,
            "declared_footprint_p": score, "declared_clear_p": clear, "site_cells": 9,
            "site_cells_safe_touchdown": cells_safe, "flight_time_s": 100.0, "omniscient_time_s": 50.0,
            "frames": 10, "compute_s": 1.0, "path_m": 500.0, "distance_to_destination_m": 20.0}


def test_the_summary_tests_each_declared_probability_against_its_own_event():
    # GIVEN 41 declarations: one unsafe touchdown; three sites with a cell not safe at the touchdown
    rows = ([_row("ours", s, True, 0.995, 0.97, 9 if s > 2 else 8) for s in range(40)]
            + [_row("ours", 40, False, 0.99, 0.95, 8)] + [_row("geometric", s, True, None) for s in range(5)])
    tests = honesty(rows)
    # THEN each number is tested, the footprint's against the touchdowns, the site's against its cells
    assert list(tests) == [("ours", "P(touchdown footprint safe)"), ("ours", "P(site clear)")]
    t, _ = tests["ours", "P(touchdown footprint safe)"]
    assert (t.declarations, t.unsafe) == (41, 1)
    assert t.p_value == pytest.approx(1 - np.prod(1 - np.array([0.005] * 40 + [0.01])))
    c, _ = tests["ours", "P(site clear)"]
    assert (c.declarations, c.unsafe) == (41, 4) and c.mean_risk == pytest.approx((40 * 0.03 + 0.05) / 41)
    plan = Plan.make("ours,geometric", 41, 0, "oracle", load_config(overrides={"city": {"size_m": 100.0}}))
    md = summary_markdown(rows, plan)
    assert "## Is the declared probability honest?" in md
    assert (f"| ours | P(touchdown footprint safe) | 41 | 1 | {t.mean_risk:.4f} | {t.p_value:.3f} | "
            f"{t.critical} |") in md
    assert f"| ours | P(site clear) | 41 | 4 | {c.mean_risk:.4f} |" in md
    # the per-bin verdict is gone (a bin of all-safe landings cannot fail it); the bins describe
    assert "| observed safe | 95% interval |\n" in md and "95% interval | inside |" not in md
    assert "| ours | oracle | 41 | 97.6% (40) | 2.4% (1) | 2.44% of 41 (" in md  # over the declared sites
