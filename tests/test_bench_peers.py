"""`cavplan bench peers`: one candidate set for every side, the same verdicts, the CLI."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest

from cavplan.bench import peers as bp
from cavplan.cli import main


def _poly(conds: list[tuple[float, int, float]]) -> np.ndarray:
    """Monomial coefficients of the polynomial with p^(order)(t) = value for each condition."""
    n = len(conds)
    a = np.zeros((n, n))
    for i, (t, order, _) in enumerate(conds):
        for j in range(order, n):
            a[i, j] = math.factorial(j) / math.factorial(j - order) * t ** (j - order)
    return np.linalg.solve(a, np.array([c[2] for c in conds]))


def _on_grid(c: np.ndarray, t_f: float, t: np.ndarray) -> np.ndarray:
    """p(t) up to t_f, then p(t_f) + p'(t_f)(t − t_f) (the polynomials end with p'' = 0)."""
    p, dp = np.polynomial.Polynomial(c), np.polynomial.Polynomial(c).deriv()
    return np.where(t <= t_f, p(np.minimum(t, t_f)), p(t_f) + dp(t_f) * (t - t_f))


def _cavplan(problem):
    lon, lat = problem.lon_batch(), problem.lat_batch()
    return bp.run_cavplan(problem, lon, lat, bp.cavplan_check_args(problem))


def test_cavplan_candidates_are_the_closed_form_polynomials():
    problem = bp.build_problem(40, seed=3)
    lon, lat, _ = _cavplan(problem)
    t = problem.grid
    (s0, v0, a0), (d0, dd0, ddd0) = problem.x0_lon, problem.x0_lat
    for k in (0, 7, 19, 39):
        tf, vf, df = problem.t_end[k], problem.v_end[k], problem.d_end[k]
        quartic = _poly([(0, 0, s0), (0, 1, v0), (0, 2, a0), (tf, 1, vf), (tf, 2, 0.0)])
        assert np.max(np.abs(lon.s[k] - _on_grid(quartic, tf, t))) < 1e-9
        assert np.max(np.abs(lon.v[k] - _on_grid(np.polynomial.Polynomial(quartic).deriv().coef,
                                                 tf, t))) < 1e-9  # fmt: skip
        quintic = _poly([(0, 0, d0), (0, 1, dd0), (0, 2, ddd0), (tf, 0, df), (tf, 1, 0.0),
                         (tf, 2, 0.0)])  # fmt: skip
        assert np.max(np.abs(lat.s[k] - _on_grid(quintic, tf, t))) < 1e-9


def test_frenetix_evaluates_the_same_candidates():
    pytest.importorskip("frenetix")
    problem = bp.build_problem(60, seed=5)
    lon, lat, _ = _cavplan(problem)
    _, s, d = bp.frenetix_samples(problem)
    rows = ~np.isnan(s).any(axis=1)  # frenetix stops filling a row where ṡ < 0
    assert rows.sum() >= 50
    assert np.max(np.abs(s[rows] - lon.s[rows])) < 1e-9
    assert np.max(np.abs(d[rows] - lat.s[rows])) < 1e-9


def test_feasibility_agrees_with_frenetix():
    pytest.importorskip("frenetix")
    problem = bp.build_problem(400, seed=1, d_range=0.0)
    ok_cav = _cavplan(problem)[2]
    ok_fx, _, _ = bp.frenetix_samples(problem)
    assert 0 < ok_cav.sum() < problem.size  # both verdicts occur
    assert np.array_equal(ok_cav, ok_fx)


def test_feasibility_agrees_with_the_reactive_planner():
    pytest.importorskip("commonroad_rp")
    problem = bp.build_problem(80, seed=2, d_range=0.0)
    ok_cav = _cavplan(problem)[2]
    ok_rp = bp.run_reactive_planner(bp._rp_planner(problem), problem)
    assert 0 < ok_cav.sum() < problem.size
    assert np.array_equal(ok_cav, ok_rp)


def test_missing_peer_is_reported_not_raised(monkeypatch):
    monkeypatch.setitem(sys.modules, "frenetix", None)  # import frenetix now fails
    monkeypatch.setitem(sys.modules, "commonroad_rp.reactive_planner", None)
    problem = bp.build_problem(20)
    ref = np.ones(20, dtype=bool)
    out = bp.frenetix_peers(problem, 1, ref)
    out["commonroad_rp"] = bp.reactive_planner_peer(problem, 1, ref)
    for e in out.values():
        assert e["available"] is False and e["reason"] and e["candidates_per_s"] is None


def test_cli_json(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "peers", "--json", "--candidates", "40", "--repeats", "1"])
    assert exc.value.code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["machine"]["cpus"] >= 1 and out["machine"]["python"]
    assert out["problem"]["grid_points"] == 51 and out["target_ratio"] == 1.5
    (case,) = out["cases"]
    assert case["candidates"] == 40
    assert case["cavplan"]["available"] and case["cavplan"]["candidates_per_s"] > 0
    for side in ("frenetix", "frenetix_concurrent", "commonroad_rp"):
        e = case[side]
        for key in ("available", "version", "reason", "candidates", "median_s",
                    "candidates_per_s"):  # fmt: skip
            assert key in e, (side, key)
        if e["available"]:
            assert e["candidates_per_s"] > 0 and case["ratios"][side] > 0
        else:
            assert e["reason"] and case["ratios"][side] is None


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["bench", "peerz"], "unknown bench target"),
        (["bench", "peers", "--candidates", "5"], "--candidates"),
        (["bench", "peers", "--candidates", "1k"], "--candidates"),
        (["bench", "peers", "--repeats", "0"], "--repeats"),
    ],
)
def test_cli_bad_arguments(argv, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and needle in err and err.count("\n") == 1
