"""Tests of the risk model (paper eqs. 5-8, docs/design.md §4) and its compiled kernel.

Independent truths: numerical quadrature of the Gaussian pdf (scipy.integrate.quad), hand
computations of the safety interval where both vehicles stand still (s⁺ = s⁻ = half the summed
lengths), a hand-written loop of the object iteration, Monte-Carlo sampling of independent
Gaussian objects, and per-grid-point evaluations compared with the windowed maximum.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, optimize
from scipy.special import erf
from scipy.stats import norm

from cavplan.risk.kernel import object_risk_fast
from cavplan.risk.model import (
    SIGMA_FLOOR,
    ObjectPredictions,
    SafetyGaps,
    blend_reliability,
    combine_objects,
    envelope_mass,
    evaluate_risk,
    normal_mass,
    object_risk,
)
from cavplan.safety.iss import Passageway

RNG_SEED = 20240613
GAPS = SafetyGaps(
    ego_reaction=0.3,
    ego_brake=4.0,
    other_reaction=1.0,
    other_brake_follow=4.0,
    other_brake_lead=6.0,
    ego_length=4.8,
)
T = np.arange(101) * 0.1  # 10 s horizon, 0.1 s grid


def objects(mu, sigma, v, length=4.5) -> ObjectPredictions:
    mu = np.atleast_2d(np.asarray(mu, dtype=float))
    n, g = mu.shape
    sig = np.broadcast_to(np.asarray(sigma, dtype=float), (n, g)).copy()
    vv = np.broadcast_to(np.asarray(v, dtype=float), (n, g)).copy()
    return ObjectPredictions(
        mu=mu, sigma=sig, v=vv, length=np.full(n, length), ids=tuple(f"o{i}" for i in range(n))
    )


# --------------------------------------------------------------------------- normal mass


def test_normal_mass_equals_quadrature_of_the_gaussian_pdf():
    """normal_mass(lo, hi, μ, σ) = ∫_lo^hi N(x; μ, σ²) dx (scipy quad) on random intervals."""
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(300):
        mu = rng.uniform(-50, 50)
        sigma = 10 ** rng.uniform(-1.5, 1.5)
        lo = mu + rng.uniform(-6, 4) * sigma
        hi = lo + rng.uniform(0.01, 8) * sigma

        def pdf(x, m=mu, s=sigma):
            return math.exp(-0.5 * ((x - m) / s) ** 2) / (s * math.sqrt(2 * math.pi))

        pts = [mu] if lo < mu < hi else None
        truth, _ = integrate.quad(pdf, lo, hi, points=pts, epsabs=1e-13, epsrel=1e-12)
        got = float(normal_mass(np.array(lo), np.array(hi), np.array(mu), np.array(sigma)))
        assert got == pytest.approx(truth, abs=1e-10)


def test_normal_mass_is_the_corrected_paper_formula():
    """The paper prints erf((lo−μ)/σ) − erf((hi−μ)/σ): that is ≤ 0 (erf increases) and lacks √2.

    The corrected form ½[erf((hi−μ)/(σ√2)) − erf((lo−μ)/(σ√2))] is what normal_mass returns; it is
    ≥ 0, and neither the literal formula nor its negation equals the normal mass.
    """
    rng = np.random.default_rng(RNG_SEED + 1)
    mu = rng.uniform(-10, 10, 500)
    sigma = rng.uniform(0.2, 5, 500)
    lo = mu + rng.uniform(-3, 2, 500) * sigma
    hi = lo + rng.uniform(0.1, 4, 500) * sigma
    got = normal_mass(lo, hi, mu, sigma)
    literal = erf((lo - mu) / sigma) - erf((hi - mu) / sigma)
    corrected = 0.5 * (
        erf((hi - mu) / (sigma * np.sqrt(2))) - erf((lo - mu) / (sigma * np.sqrt(2)))
    )
    assert np.all(got >= 0.0) and np.all(got <= 1.0)
    assert np.all(literal <= 0.0)
    np.testing.assert_allclose(got, corrected, atol=1e-14)
    # the sign flip alone is not enough: the missing √2 (and ½) changes the value
    assert np.max(np.abs(-literal - got)) > 0.1


# --------------------------------------------------------------------------- single objects


def straight_candidate(s0=150.0, v=4.0):
    s = (s0 + v * T)[None]
    return s, np.full_like(s, v)


def test_far_object_has_no_risk_and_coincident_object_is_certain():
    """Object 1 km away → p̃ ≈ 0; object on the ego's position with σ = 0.1 m → p̃ ≈ 1.

    With p_rel = 1, p_risk = p_N; a full window over the whole horizon.
    """
    s, v = straight_candidate()
    window = np.ones_like(s, dtype=bool)
    far = objects(s[0] + 1000.0, 5.0, 4.0)
    p, pt = evaluate_risk(s, v, window, far, GAPS, p_rel=1.0)
    assert pt[0, 0] < 1e-12 and p[0] < 1e-12
    near = objects(s[0], 0.1, 4.0)
    p, pt = evaluate_risk(s, v, window, near, GAPS, p_rel=1.0)
    assert pt[0, 0] > 1 - 1e-9 and p[0] > 1 - 1e-9


def _hand_mass(d, sig):
    return norm.cdf((4.65 - d) / sig) - norm.cdf((-4.65 - d) / sig)


def _hand_envelope(d, sig, floor=SIGMA_FLOOR):
    """max over σ' ∈ [floor, σ] of the hand formula: a bounded scalar search (scipy) and a grid
    of 2,001 points, the larger of the two."""
    if sig <= floor:
        return _hand_mass(d, floor)
    res = optimize.minimize_scalar(
        lambda x: -_hand_mass(d, x), bounds=(floor, sig), method="bounded",
        options={"xatol": 1e-10},
    )  # fmt: skip
    grid = np.linspace(floor, sig, 2001)
    return max(-res.fun, _hand_mass(d, grid).max(), _hand_mass(d, floor), _hand_mass(d, sig))


def test_standing_vehicles_interval_by_hand():
    """Both at rest: s⁺ = s⁻ = (4.8 + 4.5)/2 = 4.65 m, so the mass is Φ((4.65 − d)/σ) −
    Φ((−4.65 − d)/σ) for an object d metres ahead (hand formula with scipy.stats.norm); p̃ is its
    maximum over σ' ∈ [σ_floor, σ] (the σ rule), found by a bounded search. It equals the mass at
    σ where μ lies outside the interval and σ is below the maximiser (12 m, σ = 3: 7.35 m out),
    and is ≈ 1 where μ lies inside."""
    s = np.full((1, T.size), 150.0)
    v = np.zeros_like(s)
    window = np.ones_like(s, dtype=bool)
    for d, sig in [(0.0, 1.0), (4.0, 2.0), (-6.0, 1.5), (12.0, 3.0), (30.0, 40.0), (0.0, 1e3)]:
        _, pt = evaluate_risk(s, v, window, objects(s[0] + d, sig, 0.0), GAPS, 1.0)
        assert pt[0, 0] == pytest.approx(_hand_envelope(d, sig), abs=1e-9)
        assert pt[0, 0] >= _hand_mass(d, sig) - 1e-12  # never below the plain mass
    _, pt = evaluate_risk(s, v, window, objects(s[0] + 12.0, 3.0, 0.0), GAPS, 1.0)
    assert pt[0, 0] == pytest.approx(_hand_mass(12.0, 3.0), abs=1e-12)
    _, pt = evaluate_risk(s, v, window, objects(s[0] + 1.0, 1e3, 0.0), GAPS, 1.0)
    assert pt[0, 0] > 1 - 1e-9  # a very uncertain car is not "no car"


# --------------------------------------------------------------------------- the σ rule


def test_envelope_mass_is_the_maximum_over_smaller_sigmas():
    """envelope_mass(lo, hi, μ, σ) = max over σ' ∈ [σ_floor, max(σ, σ_floor)] of the normal mass:
    against a bounded scalar search plus a log-spaced grid (scipy.stats.norm) on 400 random
    intervals, μ inside, below and above, finite and infinite upper ends, σ from 0.01 to 1e6."""
    rng = np.random.default_rng(RNG_SEED + 1)
    floor = 0.1
    for _ in range(400):
        lo = rng.uniform(-30, 30)
        hi = np.inf if rng.uniform() < 0.2 else lo + rng.uniform(0.0, 25.0)
        mu = rng.uniform(-60, 60)
        sig = 10 ** rng.uniform(-2, 6)

        def mass(x, lo=lo, hi=hi, mu=mu):
            return norm.cdf((hi - mu) / x) - norm.cdf((lo - mu) / x)

        top = max(sig, floor)
        grid = np.geomspace(floor, top, 3001) if top > floor else np.array([floor])
        truth = mass(grid).max()
        if top > floor:
            res = optimize.minimize_scalar(
                lambda x, m=mass: -m(x), bounds=(floor, top), method="bounded",
                options={"xatol": 1e-12},
            )  # fmt: skip
            truth = max(truth, -res.fun)
        got = float(envelope_mass(np.array(lo), np.array(hi), np.array(mu), sig, floor))
        assert got == pytest.approx(truth, abs=2e-7), (lo, hi, mu, sig)
        assert got >= mass(max(sig, floor)) - 1e-12


def test_envelope_mass_never_falls_as_sigma_grows():
    """For 2,000 random intervals and μ, the envelope at σ₂ ≥ σ₁ is at least that at σ₁, while
    the plain normal mass does fall (μ inside: the bug the σ rule fixes)."""
    rng = np.random.default_rng(RNG_SEED + 2)
    n = 2000
    lo = rng.uniform(-30, 30, n)
    hi = np.where(rng.uniform(size=n) < 0.2, np.inf, lo + rng.uniform(0, 25, n))
    mu = rng.uniform(-60, 60, n)
    s1 = 10 ** rng.uniform(-3, 5, n)
    s2 = s1 * 10 ** rng.uniform(0, 4, n)
    e1, e2 = envelope_mass(lo, hi, mu, s1), envelope_mass(lo, hi, mu, s2)
    assert np.all(e2 >= e1 - 1e-15)
    assert np.any(normal_mass(lo, hi, mu, s2) < normal_mass(lo, hi, mu, s1) - 0.1)


def test_extent_is_a_region_behind_the_front():
    """An object of extent e with front μ meets [lo, hi] iff μ ∈ [lo, hi + e]: its p̃ equals the
    p̃ of a plain object whose interval is widened by e (hand: standing vehicles, ±4.65 m), and the
    virtual object (hidden) is the limit e = ∞. v_slow enters s⁺ only: with the ego at 8 m/s
    behind an object at 8 m/s whose slowest speed is 0, s⁺ is that of a standing leader."""
    s = np.full((1, T.size), 150.0)
    v = np.zeros_like(s)
    window = np.ones_like(s, dtype=bool)
    mu = np.full((1, T.size), 140.0)
    for e in (0.0, 3.0, 8.0):
        o = ObjectPredictions(
            mu=mu, sigma=np.full_like(mu, 2.0), v=np.zeros_like(mu), length=np.array([4.5]),
            ids=("o",), extent=np.full_like(mu, e),
        )  # fmt: skip
        _, pt = evaluate_risk(s, v, window, o, GAPS, 1.0)
        truth = float(envelope_mass(np.array(150 - 4.65), np.array(150 + 4.65 + e), 140.0, 2.0))
        assert pt[0, 0] == pytest.approx(truth, abs=1e-12)
    hidden = ObjectPredictions(
        mu=mu, sigma=np.full_like(mu, 2.0), v=np.zeros_like(mu), length=np.array([4.5]),
        ids=("virtual",), hidden=np.array([True]),
    )  # fmt: skip
    _, pt = evaluate_risk(s, v, window, hidden, GAPS, 1.0)
    assert pt[0, 0] == pytest.approx(norm.cdf((140.0 - (150 - 4.65)) / 2.0), abs=1e-12)
    # v_slow: the ego follows an object 30 m ahead, both at 8 m/s
    s8, v8 = straight_candidate(100.0, 8.0)
    mu8 = s8 + 30.0
    base = objects(mu8[0], 1.0, 8.0)
    slow = ObjectPredictions(
        mu=base.mu, sigma=base.sigma, v=base.v, length=base.length, ids=base.ids,
        v_slow=np.zeros_like(base.v),
    )  # fmt: skip
    w = np.ones_like(s8, dtype=bool)
    _, p_fast = evaluate_risk(s8, v8, w, base, GAPS, 1.0)
    _, p_slow = evaluate_risk(s8, v8, w, slow, GAPS, 1.0)
    # s⁺ at 8 m/s behind a standing car: 8·0.3 + 64/8 + 4.65 = 15.05 m < 30 m; both small
    assert p_slow[0, 0] >= p_fast[0, 0]
    hand = norm.cdf((8 * 0.3 + 64 / 8 + 4.65 - 30.0) / 1.0) - norm.cdf((-4.65 - 30.0) / 1.0)
    assert p_slow[0, 0] == pytest.approx(hand, abs=1e-12)


# --------------------------------------------------------------------------- several objects


def test_two_objects_iteration_by_hand_and_monte_carlo():
    """p_N = p0 + (1 − p0)·p1 (hand loop) and = P(object 0 or object 1 inside), Monte-Carlo.

    Standing ego and objects, constant σ: the interval is [s − 4.65, s + 4.65] for both objects.
    """
    s = np.full((1, T.size), 150.0)
    v = np.zeros_like(s)
    window = np.ones_like(s, dtype=bool)
    mus = [150.0 + 5.0, 150.0 - 7.0]
    sigmas = [2.0, 3.0]
    objs = objects(np.array([np.full(T.size, m) for m in mus]), np.array(sigmas)[:, None], 0.0)
    p, pt = evaluate_risk(s, v, window, objs, GAPS, p_rel=1.0)
    p_acc = pt[0, 0]  # hand iteration of eq. 8b-c
    for i in range(1, pt.shape[1]):
        p_acc = p_acc + (1.0 - p_acc) * pt[0, i]
    assert p[0] == pytest.approx(p_acc, abs=1e-14)
    rng = np.random.default_rng(RNG_SEED)
    n = 400_000
    inside = np.zeros(n, dtype=bool)
    for m, sg in zip(mus, sigmas, strict=True):
        x = rng.normal(m, sg, n)
        inside |= (x >= 150.0 - 4.65) & (x <= 150.0 + 4.65)
    p_mc = inside.mean()
    se = math.sqrt(p_mc * (1 - p_mc) / n)
    assert abs(p[0] - p_mc) < 5 * se + 1e-4


def test_combine_objects_matches_hand_loop_on_random_values():
    """combine_objects over the last axis equals the literal recursion of eq. 8b-c."""
    rng = np.random.default_rng(RNG_SEED)
    pt = rng.uniform(0, 1, (50, 7))
    pt[::5, 2] = 0.0
    pt[::7, 4] = 1.0
    got = combine_objects(pt)
    for k in range(pt.shape[0]):
        acc = pt[k, 0]
        for i in range(1, pt.shape[1]):
            acc = acc + (1 - acc) * pt[k, i]
        assert got[k] == pytest.approx(acc, abs=1e-13)
    assert combine_objects(np.zeros((3, 0))).tolist() == [0.0, 0.0, 0.0]
    assert blend_reliability(np.array(0.2), 0.9) == pytest.approx(0.1 + 0.9 * 0.2)


def test_reliability_floor_and_set_based_zero():
    """p_rel = 0.9: every candidate with a passageway has p_risk ≥ 0.1 (even with no objects at
    risk); candidates without a passageway (empty window) have p_risk exactly 0."""
    rng = np.random.default_rng(RNG_SEED)
    k = 60
    s = 140.0 + rng.uniform(0, 8, (k, 1)) * T[None]
    v = np.gradient(s, T, axis=1)
    i_lo = rng.integers(0, 60, k)
    i_hi = i_lo + rng.integers(0, 40, k)
    window = (np.arange(T.size)[None] >= i_lo[:, None]) & (np.arange(T.size)[None] <= i_hi[:, None])
    window[::3] = False  # no passageway
    objs = objects(
        np.stack([100 + 8.3 * T, 500 + 0 * T, 160 + 2 * T]), np.array([[2.0], [1.0], [0.5]]), 5.0
    )
    for o in (objs, objects(np.full((1, T.size), 1e5), 1.0, 0.0)):
        p, _ = evaluate_risk(s, v, window, o, GAPS, p_rel=0.9)
        has = window.any(axis=1)
        assert np.all(p[has] >= 0.1 - 1e-12)
        assert np.all(p[~has] == 0.0)
        assert np.all(p <= 1.0)


def test_max_is_taken_over_the_passageway_only():
    """p̃ = max over the window of the per-point mass; the maximiser lies in [t_PNR, t_PGA];
    moving the object's closest approach outside the window lowers p̃.

    Ego at 4 m/s; the object is 7 m ahead of the ego at t* (just outside s⁺ ≈ 6.5 m, so the mass
    has a unique peak) and drifts away by 9 m/s·|t − t*|. Window [3 s, 7 s]. Per-point masses
    come from single-point windows.
    """
    s, v = straight_candidate(140.0, 4.0)
    i_pnr, i_pga = 30, 70
    window = np.zeros_like(s, dtype=bool)
    window[0, i_pnr : i_pga + 1] = True

    def p_tilde(t_star, win):
        mu = s[0] + 7.0 + 3.0 * np.abs(T - t_star) * 3.0
        return object_risk(s, v, win, objects(mu, 1.0, 4.0), GAPS)[0, 0], mu

    for t_star in (3.0, 5.0, 6.6):
        got, mu = p_tilde(t_star, window)
        per_point = []
        for i in range(T.size):
            w1 = np.zeros_like(window)
            w1[0, i] = True
            per_point.append(object_risk(s, v, w1, objects(mu, 1.0, 4.0), GAPS)[0, 0])
        per_point = np.array(per_point)
        arg = int(np.argmax(np.where(window[0], per_point, -1.0)))
        assert i_pnr <= arg <= i_pga
        assert got == pytest.approx(per_point[i_pnr : i_pga + 1].max(), abs=1e-15)
        assert arg == int(round(t_star / 0.1))
    inside, _ = p_tilde(5.0, window)
    for t_star in (1.0, 8.5, 9.8):  # closest approach before t_PNR or after t_PGA
        outside, _ = p_tilde(t_star, window)
        assert outside < inside - 0.05


# --------------------------------------------------------------------------- numba kernel


def test_numba_kernel_equals_numpy_model():
    """object_risk_fast(passageway) = object_risk(window mask) on 200 random candidates × 6
    objects (random speeds, slowest speeds, σ (one of them ∞: unknown), lengths, extents (one
    hidden object), windows; some candidates without a passageway)."""
    rng = np.random.default_rng(RNG_SEED)
    k, n_o, g = 200, 6, T.size
    v0 = rng.uniform(0, 10, (k, 1))
    acc = rng.uniform(-1, 1, (k, 1))
    v = np.clip(v0 + acc * T[None], 0, None)
    s = 120 + rng.uniform(0, 30, (k, 1)) + np.cumsum(v, axis=1) * 0.1
    mu = rng.uniform(80, 180, (n_o, 1)) + rng.uniform(0, 10, (n_o, 1)) * T[None]
    sigma = rng.uniform(0.2, 6, (n_o, 1)) + rng.uniform(0, 0.5, (n_o, 1)) * T[None]
    vo = rng.uniform(0, 12, (n_o, g))
    sigma[4] = np.inf
    objs = ObjectPredictions(
        mu=mu, sigma=sigma, v=vo, length=rng.uniform(3, 12, n_o), ids=tuple("abcdef"),
        extent=rng.uniform(0, 1, (n_o, 1)) * rng.uniform(0, 30, (n_o, 1)) * T[None] / 10,
        v_slow=vo * rng.uniform(0, 1, (n_o, g)), hidden=np.arange(n_o) == 5,
    )  # fmt: skip
    i_pnr = rng.integers(0, 80, k)
    i_pga = np.minimum(i_pnr + rng.integers(0, 60, k), g - 1)
    leaves = rng.uniform(size=k) < 0.8
    passage = Passageway(leaves, rng.uniform(size=k) < 0.5, i_pnr, i_pga)
    window = passage.window(g)
    numpy_risk = object_risk(s, v, window, objs, GAPS)
    fast = object_risk_fast(s, v, passage, objs, GAPS)
    assert fast.shape == (k, n_o)
    assert np.max(np.abs(fast - numpy_risk)) < 1e-12
    assert np.all(fast[~leaves] == 0.0)
    assert numpy_risk.max() > 0.5  # the comparison is not vacuous
