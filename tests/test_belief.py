"""Belief math (docs/belief.md): posterior against quadrature, BeliefGrid against posterior, files.

GIVEN a prior and a trial history WHEN the posterior is computed THEN it matches a tanh-sinh
quadrature of prior x likelihood, where the likelihood is built here directly from the trial
probability (1 - t) (f + (d - f) K) + t S_n / n, independently of the Bernstein code.
"""

from __future__ import annotations

import mpmath as mp
import numpy as np
import pytest
from hypothesis import Phase, given, settings
from hypothesis import strategies as st
from scipy import integrate, special, stats

from landsite.belief import BeliefGrid, BetaMixture, exceedance, posterior
from landsite.belief import beta as beta_mod
from landsite.errors import FileFormatError, InputError

# ------------------------------------------------------------------------------------ reference


def quadrature_reference(a, b, outcomes, theta, hit, fa, kappa):
    """(exceedance, mean, normaliser Z, integrand f) by mpmath tanh-sinh, 30 digits."""
    mp.mp.dps = 30
    a, b, kappa = mp.mpf(a), mp.mpf(b), mp.mpf(kappa)
    theta, hit, fa = ([mp.mpf(v) for v in seq] for seq in (theta, hit, fa))

    def likelihood(k):
        value, successes = mp.mpf(1), 0
        for n, h in enumerate(outcomes):
            p = fa[n] + (hit[n] - fa[n]) * k
            if n > 0:
                p = (1 - theta[n]) * p + theta[n] * mp.mpf(successes) / n
            value *= p if h else 1 - p
            successes += h
        return value

    def f(k):
        return k ** (a - 1) * (1 - k) ** (b - 1) * likelihood(k)

    below = mp.quad(f, [0, kappa])
    above = mp.quad(f, [kappa, 1])
    z = below + above
    mean = mp.quad(lambda k: k * f(k), [0, kappa, 1]) / z
    return float(above / z), float(mean), z, f


shape_param = st.floats(0.5, 20.0)
histories = st.integers(1, 8).flatmap(lambda n: st.tuples(
    st.lists(st.integers(0, 1), min_size=n, max_size=n),
    st.lists(st.floats(0.0, 0.99), min_size=n, max_size=n),
    st.lists(st.floats(0.5, 1.0, exclude_min=True), min_size=n, max_size=n),
    st.lists(st.floats(0.0, 0.5, exclude_max=True), min_size=n, max_size=n),
    st.booleans(),
))


# no shrinking: each example costs three 30-digit quadratures, and a failure prints its example anyway
@pytest.mark.slow
@settings(max_examples=60, deadline=None, phases=[Phase.explicit, Phase.reuse, Phase.generate])
@given(a=shape_param, b=shape_param, history=histories, kappa=st.floats(0.01, 0.99))
def test_posterior_matches_quadrature(a, b, history, kappa):
    outcomes, theta, hit, fa, scalars = history
    if scalars:  # one value for every trial, passed as floats
        theta, hit, fa = ([seq[0]] * len(outcomes) for seq in (theta, hit, fa))
        mix = posterior(a, b, outcomes, theta[0], hit[0], fa[0])
    else:
        mix = posterior(a, b, outcomes, theta, hit, fa)
    want_exc, want_mean, z, f = quadrature_reference(a, b, outcomes, theta, hit, fa, kappa)
    assert np.all(mix.weights >= 0)
    assert abs(mix.weights.sum() - 1.0) < 1e-12
    assert abs(mix.exceedance(kappa) - want_exc) < 1e-9
    assert abs(mix.mean() - want_mean) < 1e-9
    # the density, where it is moderate, matches prior x likelihood / Z (relative)
    k = 0.37
    want_pdf = float(f(mp.mpf(k)) / z)
    assert mix.pdf(k) == pytest.approx(want_pdf, rel=1e-9, abs=1e-12)


def test_posterior_edge_case_by_hand():
    # GIVEN a flat prior, one success with d = 0.8, f = 0.2: posterior prop. to 0.2 + 0.6 K
    mix = posterior(1.0, 1.0, [1], hit=0.8, false_alarm=0.2)
    # Z = 0.2 + 0.3 = 0.5; Pr(K > 1/2) = (0.1 + 0.3 * 0.75) / 0.5; mean = (0.1 + 0.2) / 0.5
    assert mix.exceedance(0.5) == pytest.approx(0.65, abs=1e-14)
    assert mix.mean() == pytest.approx(0.6, abs=1e-14)
    assert mix.pdf(0.5) == pytest.approx(1.0, abs=1e-14)


def test_theta_uses_the_success_rate_so_far():
    # t -> its effect: with t = 0.5 the second trial's success probability is 0.5 p(K) + 0.5 S_1 / 1
    # GIVEN a first success, a second failure: L = K * (1 - 0.5 K - 0.5) = 0.5 K (1 - K)
    # so the posterior of a flat prior is Beta(2, 2).
    mix = posterior(1.0, 1.0, [1, 0], theta=[0.7, 0.5])  # theta[0] is unused
    assert mix.exceedance(0.3) == pytest.approx(stats.beta(2, 2).sf(0.3), abs=1e-14)


# ------------------------------------------------------------------------------------ conjugate


@settings(max_examples=40, deadline=None)
@given(a=st.floats(0.01, 500.0), b=st.floats(0.01, 500.0),
       outcomes=st.lists(st.integers(0, 1), min_size=0, max_size=12), kappa=st.floats(1e-6, 1 - 1e-6))
def test_independent_perfect_sensor_is_exactly_conjugate(a, b, outcomes, kappa):
    n, s = len(outcomes), sum(outcomes)
    mix = posterior(a, b, outcomes)  # theta = 0, hit = 1, false_alarm = 0
    want = np.zeros(n + 1)
    want[s] = 1.0
    assert mix.weights.tolist() == want.tolist()
    assert mix.alphas[s] == a + s and mix.betas[s] == b + (n - s)
    assert mix.exceedance(kappa) == special.betainc(b + (n - s), a + s, 1 - kappa)
    assert mix.mean() == (a + s) / ((a + s) + (b + (n - s)))


@pytest.mark.parametrize("distinct", [3, None])
def test_grid_perfect_sensor_is_exactly_conjugate(distinct):
    rng = np.random.default_rng(7)
    grid, a, b = _random_grid(rng, (20, 30), n_max=6, distinct=distinct)
    assert (grid._prior_table_index() is not None) == bool(distinct)  # both exceedance paths
    for _ in range(6):
        cells = np.flatnonzero(rng.random(a.size) < 0.7)
        grid.apply_trials(cells, rng.integers(0, 2, cells.size))
    n, s = grid.trial_counts(), grid.success_counts()
    assert np.array_equal(grid.weights, (np.arange(grid.n_max + 1) == s[..., None]).astype(float))  # m = S
    rtol = 0.0 if distinct else 1e-13  # the label-table path tabulates scipy's betainc, the other its own
    for kappa in (0.3, 0.9):
        np.testing.assert_allclose(grid.exceedance(kappa), special.betainc(b + (n - s), a + s, 1 - kappa),
                                   rtol=rtol, atol=0.0)
    assert np.array_equal(grid.mean(), (a + s) / (a + b + n))


# ------------------------------------------------------------------------------------ grid


def _random_grid(rng, shape, n_max, distinct=None):
    """A grid with random priors in [0.5, 20]; ``distinct`` of them (a label-table prior) or all."""
    if distinct:
        table = rng.uniform(0.5, 20.0, (distinct, 2))
        labels = rng.integers(0, distinct, shape)
        a, b = table[labels, 0], table[labels, 1]
    else:
        a, b = rng.uniform(0.5, 20.0, shape), rng.uniform(0.5, 20.0, shape)
    return BeliefGrid(a, b, n_max), a, b


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), distinct=st.sampled_from([2, None]), levels=st.integers(1, 6))
def test_grid_agrees_with_posterior_cell_by_cell(seed, distinct, levels):
    rng = np.random.default_rng(seed)
    shape = (16, 16)
    grid, a, b = _random_grid(rng, shape, n_max=6, distinct=distinct)
    assert (grid._prior_table_index() is not None) == bool(distinct)  # both exceedance paths
    trials = [[] for _ in range(a.size)]  # (outcome, theta, hit, false_alarm) per cell
    for _ in range(levels):
        theta = float(rng.choice([0.0, rng.uniform(0, 0.99)]))
        hit = float(rng.choice([1.0, rng.uniform(0.51, 1.0)]))
        fa = float(rng.choice([0.0, rng.uniform(0.0, 0.49)]))
        cells = rng.choice(a.size, size=rng.integers(1, a.size), replace=False)
        outcomes = rng.integers(0, 2, cells.size)
        if rng.random() < 0.5:
            grid.apply_trials(cells, outcomes, theta, hit, fa)
        else:
            grid.apply_trials(np.unravel_index(cells, shape), outcomes, theta, hit, fa)
        for c, h in zip(cells, outcomes, strict=True):
            trials[c].append((h, theta, hit, fa))
        kappa = float(rng.uniform(0.05, 0.95))
        got = grid.exceedance(kappa)  # cached and refreshed between levels
    means = grid.mean()
    history = grid.history
    for c in range(a.size):
        i, j = divmod(c, shape[1])
        h, t, d, f = (list(v) for v in zip(*trials[c], strict=True)) if trials[c] else ([], 0, 1, 0)
        mix = posterior(a[i, j], b[i, j], h, t, d, f)
        assert abs(got[i, j] - mix.exceedance(kappa)) < 1e-12
        assert abs(means[i, j] - mix.mean()) < 1e-12
        cell = grid.to_mixture(i, j)
        np.testing.assert_allclose(cell.weights, mix.weights, rtol=1e-12, atol=1e-15)
        assert history[i, j, : len(h)].tolist() == h
        assert np.all(history[i, j, len(h):] == -1)
    assert np.array_equal(grid.trial_counts().ravel(), [len(t) for t in trials])
    assert np.array_equal(grid.success_counts().ravel(), [sum(x[0] for x in t) for t in trials])


@settings(max_examples=15, deadline=None, phases=[Phase.explicit, Phase.reuse, Phase.generate])
@given(a=shape_param, b=shape_param, history=histories, kappa=st.floats(0.05, 0.95),
       future=st.integers(1, 3), seed=st.integers(0, 2**32 - 1))
def test_outlook_is_the_predictive_success_and_the_exceedance_after_successes(a, b, history, kappa,
                                                                              future, seed):
    # GIVEN a cell with a history, and the sensor model of the trials still to come
    outcomes, theta, hit, fa, _ = history
    rng = np.random.default_rng(seed)
    nxt = [(float(rng.uniform(0, 0.99)), float(rng.uniform(0.51, 1.0)), float(rng.uniform(0, 0.49)))
           for _ in range(future)]
    grid = BeliefGrid(np.full((1, 2), a), np.full((1, 2), b), n_max=len(outcomes) + future)
    for n, h in enumerate(outcomes):
        grid.apply_trials(np.array([0, 1]), np.array([h, 1 - h]), theta[n], hit[n], fa[n])
    before = (grid.exceedance(kappa).copy(), grid.weights.copy())
    # THEN the predictive success is the ratio of marginal likelihoods Z(h, 1) / Z(h) (quadrature)
    t1, d1, f1 = nxt[0]
    got = grid.success_probability(np.array([0]), t1, d1, f1)[0]
    *_, z, _ = quadrature_reference(a, b, outcomes, theta, hit, fa, kappa)
    *_, z1, _ = quadrature_reference(a, b, [*outcomes, 1], [*theta, t1], [*hit, d1], [*fa, f1], kappa)
    assert abs(got - float(z1 / z)) < 1e-9
    fresh = BeliefGrid(np.full((1, 1), a), np.full((1, 1), b), n_max=1)  # the first trial: no theta
    want = f1 + (d1 - f1) * a / (a + b)
    assert fresh.success_probability(np.array([0]), t1, d1, f1)[0] == pytest.approx(want)
    # and the exceedance after the successes is the posterior's with them appended (cell 0 gets them
    # all, cell 1 only the last), with nothing changed in the grid
    mask = [np.array([True, n == future - 1]) for n in range(future)]
    after = grid.exceedance_after(kappa, np.array([0, 1]), [(m, *r) for m, r in zip(mask, nxt, strict=True)])
    t, d, f = (list(v) for v in zip(*nxt, strict=True))
    want0 = posterior(a, b, [*outcomes, *[1] * future], [*theta, *t], [*hit, *d], [*fa, *f]).exceedance(kappa)
    flipped = [1 - h for h in outcomes]
    want1 = posterior(a, b, [*flipped, 1], [*theta, t[-1]], [*hit, d[-1]], [*fa, f[-1]]).exceedance(kappa)
    assert abs(after[0] - want0) < 1e-12 and abs(after[1] - want1) < 1e-12
    assert after[0] >= before[0][0, 0] - 1e-12  # a success never lowers the exceedance
    assert np.array_equal(grid.exceedance(kappa), before[0]) and np.array_equal(grid.weights, before[1])
    with pytest.raises(InputError, match="n_max"):
        grid.exceedance_after(kappa, np.array([0]), [(np.array([True]), *r) for r in [*nxt, nxt[0]]])
    with pytest.raises(InputError, match="mask"):
        grid.exceedance_after(kappa, np.array([0]), [(np.array([True, False]), *nxt[0])])
    with pytest.raises(InputError, match="false_alarm"):
        grid.success_probability(np.array([0]), 0.1, 0.4, 0.6)


def per_component_exceedance(grid, kappa):
    """The baseline: one betainc per component, vectorised over cells and components."""
    n = grid.trial_counts()[..., None]
    m = np.arange(grid.n_max + 1)
    live = m <= n
    a = grid.alpha0[..., None] + m
    b = grid.beta0[..., None] + np.where(live, n - m, 0)
    return np.sum(np.where(live, grid.weights * special.betainc(b, a, 1 - kappa), 0.0), axis=-1)


@pytest.mark.parametrize("distinct", [5, None])
def test_grid_exceedance_matches_per_component_betainc(distinct):
    rng = np.random.default_rng(3)
    grid, _, _ = _random_grid(rng, (40, 50), n_max=6, distinct=distinct)
    assert (grid._prior_table_index() is not None) == bool(distinct)
    for level in range(6):
        cells = np.flatnonzero(rng.random(grid.alpha0.size) < 0.8)
        fa = 0.0 if level == 2 else 0.05  # fa = 0 leaves leading zero weights (m_lo > 0)
        grid.apply_trials(cells, rng.integers(0, 2, cells.size), 0.4, 0.9, fa)
    for kappa in (0.02, 0.5, 0.97):
        np.testing.assert_allclose(grid.exceedance(kappa), per_component_exceedance(grid, kappa),
                                   rtol=1e-12, atol=1e-14)


def test_recurrence_survives_underflowing_terms():
    # GIVEN large beta and kappa near 1, the first recurrence term underflows (log T < -600)
    a = np.array([[2.0, 0.6], [1.5, 30.0]])
    b = np.array([[400.0, 900.0], [350.0, 3.0]])
    grid = BeliefGrid(a, b, n_max=8)
    for _ in range(8):
        grid.apply_trials(np.arange(4), np.array([1, 1, 0, 1]), 0.2, 0.95, 0.1)
    for kappa in (0.99, 1e-6):
        np.testing.assert_allclose(grid.exceedance(kappa), per_component_exceedance(grid, kappa),
                                   rtol=1e-10, atol=1e-300)


def test_cache_tracks_updates_and_returns_copies():
    rng = np.random.default_rng(11)
    grid, a, b = _random_grid(rng, (30, 30), n_max=4)
    first = grid.exceedance(0.6)
    before = first.copy()
    first[:] = -1.0  # the caller's copy, not the cache
    np.testing.assert_allclose(before, exceedance(a, b, 0.6), rtol=1e-13, atol=0.0)
    cells = np.arange(0, 900, 7)
    grid.apply_trials(cells, rng.integers(0, 2, cells.size), 0.3, 0.9, 0.1)
    after = grid.exceedance(0.6)
    np.testing.assert_allclose(after, per_component_exceedance(grid, 0.6), rtol=1e-12, atol=1e-15)
    untouched = np.setdiff1d(np.arange(900), cells)
    np.testing.assert_array_equal(after.ravel()[untouched], before.ravel()[untouched])
    picked = grid.exceedance(0.6, cells=np.array([7, 8]))
    assert picked.tolist() == after.ravel()[[7, 8]].tolist()
    assert grid.exceedance(0.6, cells=(np.array([0, 1]), np.array([7, 8]))).tolist() == \
        [after[0, 7], after[1, 8]]
    uncached = grid.exceedance(0.25, cells=np.array([7]))  # a kappa never computed on the whole grid
    assert uncached[0] == pytest.approx(grid.to_mixture(0, 7).exceedance(0.25), abs=1e-13)


def test_last_outcomes_and_history():
    grid = BeliefGrid(np.ones((2, 2)), np.ones((2, 2)), n_max=3)
    grid.apply_trials(np.array([0, 1]), np.array([1, 0]))
    grid.apply_trials((np.array([0]), np.array([0])), [0])
    assert grid.last_outcomes().tolist() == [[0, 0], [-1, -1]]
    assert grid.history[0, 0].tolist() == [1, 0, -1]
    with pytest.raises(ValueError):
        grid.history[0, 0, 0] = 1  # read-only view


def test_apply_trials_rejects_bad_input_and_changes_nothing():
    grid = BeliefGrid(np.full((3, 4), 2.0), np.full((3, 4), 3.0), n_max=2)
    grid.apply_trials(np.array([5]), np.array([1]), 0.2, 0.9, 0.1)
    grid.apply_trials(np.array([5]), np.array([1]), 0.2, 0.9, 0.1)
    state = [grid.weights.copy(), grid.history.copy(), grid.trial_counts(), grid.success_counts()]
    bad_calls = [
        ((np.array([1, 2, 1]), [1, 0, 1]), "more than once"),
        ((np.array([1, 5]), [1, 1]), "already has n_max = 2"),
        ((np.array([12]), [1]), "12"),
        ((np.array([-1]), [1]), "-1"),
        ((np.array([1.0]), [1]), "integer"),
        (((np.array([0]), np.array([4])), [1]), "j = 4"),
        (((np.array([3]), np.array([0])), [1]), "i = 3"),
        ((np.array([1, 2]), [1, 2]), "got 2"),
        ((np.array([1, 2]), [1, 0.5]), "0.5"),
        ((np.array([1, 2]), [1]), "does not match"),
        ((np.array([1]), [1], 1.0), "theta"),
        ((np.array([1]), [1], -0.1), "theta"),
        ((np.array([1]), [1], 0.0, 0.3, 0.3), "false_alarm"),
        ((np.array([1]), [1], 0.0, 1.2), "hit"),
        ((np.array([1]), [1], float("nan")), "theta"),
        ((np.array([1]), [1], 0.0, 1.0, [0.1, 0.2]), "one float for the level or one per cell"),
        ((np.array([1, 2]), [1, 1], 0.0, [0.9, 0.3], [0.1, 0.4]), "false_alarm"),
    ]
    for args, message in bad_calls:
        with pytest.raises(InputError, match=message):
            grid.apply_trials(*args)
        now = [grid.weights, grid.history, grid.trial_counts(), grid.success_counts()]
        assert all(np.array_equal(x, y) for x, y in zip(state, now, strict=True)), args
    grid.apply_trials(np.array([1, 2]), np.array([1, 0]))  # still usable: stale marks are no repeats


@pytest.mark.parametrize(("a", "b", "n_max", "message"), [
    (np.zeros((2, 2)), np.ones((2, 2)), 3, r"alpha0 .* 0\.0 at cell \(0, 0\)"),
    (np.ones((2, 2)), np.full((2, 2), np.nan), 3, "beta0 .* nan"),
    (np.ones((2, 2)), np.ones((2, 3)), 3, r"\(2, 2\) and \(2, 3\)"),
    (np.ones(4), np.ones(4), 3, "2-D"),
    (np.ones((2, 2)), np.ones((2, 2)), 0, "n_max"),
])
def test_grid_constructor_rejects_bad_input(a, b, n_max, message):
    with pytest.raises(InputError, match=message):
        BeliefGrid(a, b, n_max)


# ------------------------------------------------------------------------------------ bad input


@pytest.mark.parametrize(("args", "kwargs", "message"), [
    ((0.0, 1.0, [1]), {}, "alpha"),
    ((1.0, -2.0, [1]), {}, "beta"),
    ((float("nan"), 1.0, [1]), {}, "alpha .* nan"),
    ((1.0, float("inf"), [1]), {}, "beta .* inf"),
    ((1.0, 1.0, [1, 2]), {}, "got 2"),
    ((1.0, 1.0, [1, 0.5]), {}, "0.5"),
    ((1.0, 1.0, [1, float("nan")]), {}, "nan"),
    ((1.0, 1.0, ["a"]), {}, "0/1"),
    ((1.0, 1.0, [1, 0]), {"theta": 1.0}, r"theta .* \[0, 1\)"),
    ((1.0, 1.0, [1, 0]), {"theta": [0.0, -0.5]}, "-0.5"),
    ((1.0, 1.0, [1, 0]), {"hit": 0.4, "false_alarm": 0.4}, "false_alarm=0.4, hit=0.4"),
    ((1.0, 1.0, [1, 0]), {"hit": [0.9, 0.2], "false_alarm": 0.3}, "hit=0.2"),
    ((1.0, 1.0, [1, 0]), {"hit": 1.5}, "hit"),
    ((1.0, 1.0, [1, 0]), {"false_alarm": -0.1}, "false_alarm=-0.1"),
    ((1.0, 1.0, [1, 0]), {"theta": [0.1, 0.2, 0.3]}, r"one value per outcome \(2\)"),
    ((1.0, 1.0, [1, 0]), {"hit": "high"}, "hit must be a float"),
    ((1.0, 1.0, [1, 1j]), {}, "0/1 numbers"),
])
def test_posterior_rejects_bad_input(args, kwargs, message):
    with pytest.raises(InputError, match=message):
        posterior(*args, **kwargs)


@pytest.mark.parametrize("kappa", [0.0, 1.0, -0.2, 1.5, float("nan")])
def test_kappa_outside_open_unit_interval_is_rejected(kappa):
    mix = posterior(2.0, 2.0, [1])
    grid = BeliefGrid(np.ones((2, 2)), np.ones((2, 2)), 1)
    for call in (lambda: mix.exceedance(kappa), lambda: grid.exceedance(kappa),
                 lambda: exceedance(1.0, 1.0, kappa), lambda: mix.exceedance([0.5, kappa])):
        with pytest.raises(InputError, match="kappa"):
            call()


def test_beta_helpers():
    a, b = np.array([0.5, 2.0, 20.0]), np.array([3.0, 2.0, 0.7])
    kappa = np.array([0.1, 0.5, 0.9])
    np.testing.assert_allclose(exceedance(a, b, kappa), stats.beta(a, b).sf(kappa), rtol=1e-12)
    assert isinstance(exceedance(2.0, 3.0, 0.5), float)
    np.testing.assert_allclose(beta_mod.mean(a, b), a / (a + b))
    with pytest.raises(InputError, match="do not broadcast"):
        exceedance(np.ones(2), np.ones(3), 0.5)
    with pytest.raises(InputError, match=r"beta must be finite and > 0; got 0\.0"):
        beta_mod.mean(1.0, [1.0, 0.0])


def test_compiled_betainc_matches_scipy_on_a_dense_grid():
    # GIVEN shape parameters across [0.5, 60] and points across (0, 1), both tails included
    shape = np.geomspace(0.5, 60.0, 13)
    tails = np.array([1e-300, 1e-120, 1e-40, 1e-12, 1e-5, 1e-2])
    points = np.concatenate([tails, np.linspace(0.05, 0.95, 19), 1.0 - tails[3:], [1.0 - 2.0**-52]])
    p, q, x = (v.ravel() for v in np.meshgrid(shape, shape, points, indexing="ij"))
    # WHEN the compiled kernel evaluates I_x(p, q) point by point
    got = np.array([beta_mod.betainc(*v, beta_mod.log_beta_front(*v))
                    for v in zip(p, q, x, 1.0 - x, strict=True)])
    # THEN it matches scipy on scipy's well-conditioned side (its direct I_x near x = 1 is off by up to
    # 4e-11 for p = q = 1/2): relative 1e-12 down to 1e-300, absolute 1e-15 below
    want = special.betainc(p, q, x)
    want = np.where(want <= 0.5, want, 1.0 - special.betainc(q, p, 1.0 - x))
    err = np.abs(got - want)
    bad = np.where(want > 1e-300, err > 1e-12 * want, err > 1e-15)
    assert not np.any(bad), [(p[k], q[k], x[k], got[k], want[k]) for k in np.flatnonzero(bad)[:5]]
    assert np.any(want < 1e-300) and np.any(want > 1.0 - 1e-15)  # the tails were reached
    # large shape parameters: hundreds of steps, with the convergents rescaled on the way
    for v in [(1e4, 1e4, 0.495), (3e3, 50.0, 0.98), (1e6, 3e5, 0.7692)]:
        args = (*v, 1.0 - v[2])
        assert beta_mod.betainc(*args, beta_mod.log_beta_front(*args)) == \
            pytest.approx(special.betainc(*v), rel=1e-11), v


def test_beta_mixture_pdf_and_validation():
    mix = BetaMixture([0.25, 0.75], [0.5, 3.0], [2.0, 0.8])
    total, _ = integrate.quad(mix.pdf, 0, 1, limit=200)
    assert total == pytest.approx(1.0, abs=1e-7)
    k = np.array([[0.1, 0.5], [0.9, 0.99]])
    want = 0.25 * stats.beta(0.5, 2.0).pdf(k) + 0.75 * stats.beta(3.0, 0.8).pdf(k)
    np.testing.assert_allclose(mix.pdf(k), want, rtol=1e-12)
    assert mix.pdf(-0.5) == 0.0 and mix.pdf(1.5) == 0.0 and mix.pdf(0.0) == np.inf
    assert mix.exceedance(np.array([0.2, 0.8])).shape == (2,)
    assert len(mix) == 2 and "BetaMixture" in repr(mix)
    for args, message in [(([0.5, 0.6], [1, 1], [1, 1]), "sum to 1"),
                          (([1.5, -0.5], [1, 1], [1, 1]), ">= 0; got -0.5"),
                          (([1.0], [1, 1], [1, 1]), "one length"),
                          (([1.0], [0.0], [1.0]), "alphas"),
                          (([np.nan], [1.0], [1.0]), "nan")]:
        with pytest.raises(InputError, match=message):
            BetaMixture(*args)
    with pytest.raises(InputError, match="NaN"):
        mix.pdf(np.nan)


# ------------------------------------------------------------------------------------ files


@pytest.fixture
def used_grid():
    rng = np.random.default_rng(5)
    grid, _, _ = _random_grid(rng, (6, 7), n_max=4, distinct=3)
    for _ in range(3):
        cells = np.flatnonzero(rng.random(42) < 0.6)
        grid.apply_trials(cells, rng.integers(0, 2, cells.size), 0.3, 0.9, 0.05)
    return grid


def test_save_load_round_trip(tmp_path, used_grid):
    path = tmp_path / "belief.npz"
    used_grid.save(path)
    back = BeliefGrid.load(path)
    for name in ("alpha0", "beta0", "weights", "history"):
        assert np.array_equal(getattr(back, name), getattr(used_grid, name))
    assert np.array_equal(back.trial_counts(), used_grid.trial_counts())
    assert np.array_equal(back.exceedance(0.4), used_grid.exceedance(0.4))
    back.apply_trials(np.array([0]), np.array([1]), 0.1, 0.9, 0.1)  # a loaded grid is live
    assert sorted(p.name for p in tmp_path.iterdir()) == ["belief.npz"]


def test_save_failure_leaves_the_existing_file_untouched(tmp_path, used_grid, monkeypatch):
    path = tmp_path / "belief.npz"
    used_grid.save(path)
    good = path.read_bytes()

    def broken_savez(fh, **arrays):
        fh.write(b"PK\x03\x04 half a zip")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken_savez)
    with pytest.raises(OSError, match="disk full"):
        BeliefGrid(np.ones((2, 2)), np.ones((2, 2)), 1).save(path)
    assert path.read_bytes() == good
    assert sorted(p.name for p in tmp_path.iterdir()) == ["belief.npz"]


def _arrays(path):
    with np.load(path) as npz:
        return {k: npz[k] for k in npz.files}


def _edited(tmp_path, used_grid, edit):
    path = tmp_path / "belief.npz"
    used_grid.save(path)
    arrays = _arrays(path)
    edit(arrays)
    out = tmp_path / "edited.npz"
    np.savez(out, **arrays)
    return out


def _set(key, index, value):
    def edit(arrays):
        arrays[key][index] = value
    return edit


@pytest.mark.parametrize(("edit", "message"), [
    (lambda d: d.pop("weights"), "missing key 'weights'"),
    (lambda d: d.update(extra=np.zeros(1)), r"unexpected key\(s\) \['extra'\]"),
    (lambda d: d.update(kind=np.array("something else")), "'kind'"),
    (lambda d: d.update(version=np.array(99)), "format version"),
    (lambda d: d.update(beta0=np.ones((6, 8))), r"'beta0' has shape \(6, 8\), expected \(6, 7\)"),
    (lambda d: d.update(weights=np.zeros((6, 7, 4))),
     r"'weights' has shape \(6, 7, 4\), expected \(6, 7, 5\)"),
    (lambda d: d.update(trials=d["trials"].astype(np.int64)), "'trials' has dtype int64, expected int32"),
    (lambda d: d.update(alpha0=d["alpha0"].astype(np.float32)), "dtype float32"),
    (_set("alpha0", (1, 2), np.nan), r"'alpha0' holds NaN: .*nan.* at index \(1, 2\)"),
    (_set("beta0", (0, 0), -1.0), "'beta0' must be finite and > 0"),
    (_set("weights", (2, 3, 0), -0.5), r"negative weight: .*-0\.5.* at index \(2, 3, 0\)"),
    (_set("weights", (2, 3, 0), np.inf), "infinite"),
    (_set("weights", (2, 3, 0), np.nan), "'weights' holds NaN"),
    (_set("trials", (0, 0), 9), r"\[0, n_max = 4\]"),
    (_set("history", (0, 0, 3), 5), "-1 .*, 0 or 1"),
    (_set("successes", (4, 4), 3), "does not match the successes"),
    (_set("weights", (0, 0, 4), 0.25), "above the cell's trial count|sum to"),
])
def test_load_names_what_is_wrong(tmp_path, used_grid, edit, message):
    path = _edited(tmp_path, used_grid, edit)
    with pytest.raises(FileFormatError, match=message):
        BeliefGrid.load(path)


def test_load_rejects_inconsistent_history_and_weight_sums(tmp_path, used_grid):
    n = used_grid.trial_counts()
    i, j = np.argwhere(n == 1)[0]
    path = _edited(tmp_path, used_grid, _set("history", (i, j, 0), -1))
    with pytest.raises(FileFormatError, match="does not match 'trials'"):
        BeliefGrid.load(path)
    path = _edited(tmp_path, used_grid, _set("weights", (i, j, 0), used_grid.weights[i, j, 0] + 0.01))
    with pytest.raises(FileFormatError, match=rf"cell \({i}, {j}\) sum to"):
        BeliefGrid.load(path)


def test_load_rejects_truncated_garbage_pickled_and_missing_files(tmp_path, used_grid):
    path = tmp_path / "belief.npz"
    used_grid.save(path)
    data = path.read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(data[: len(data) // 2])
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file at all")
    pickled = tmp_path / "pickled.npz"
    arrays = _arrays(path)
    arrays["alpha0"] = np.array([{"a": 1}], dtype=object)
    np.savez(pickled, **arrays)
    for bad in (truncated, garbage, pickled):
        with pytest.raises(FileFormatError, match=bad.name):
            BeliefGrid.load(bad)
    with pytest.raises(FileFormatError, match="does not exist"):
        BeliefGrid.load(tmp_path / "absent.npz")
