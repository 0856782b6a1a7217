"""Track-to-track fusion by covariance intersection: the baseline to the paper's parallel use.

The paper uses L_ego and L_ext in parallel (no track-to-track fusion: of a redundant pair the
more trusted estimate is kept, :mod:`cavplan.environment.relevance`). With
``EnvironmentParams.fusion = "t2t_ci"`` a redundant pair is instead fused by covariance
intersection (Julier & Uhlmann), which stays consistent when the cross-correlation of the two
tracks is unknown:

    P⁻¹ = ω P_a⁻¹ + (1 − ω) P_b⁻¹,   x = P (ω P_a⁻¹ x_a + (1 − ω) P_b⁻¹ x_b),

with ω ∈ [0, 1] minimising tr P. The state fused here is (x [m], y [m], v [m/s]) at t_now with
P = diag(σ_pos², σ_pos², σ_v²) of each estimate predicted to t_now.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.optimize import minimize_scalar

from cavplan.environment.objects import LanePrediction, ObjectState


def covariance_intersection(xa, Pa, xb, Pb) -> tuple[np.ndarray, np.ndarray, float]:
    """(x, P, ω) of the covariance intersection of (xa, Pa) and (xb, Pb), ω minimising tr P."""
    xa, xb = np.asarray(xa, float), np.asarray(xb, float)
    Ia, Ib = np.linalg.inv(Pa), np.linalg.inv(Pb)

    def trace(w: float) -> float:
        return float(np.trace(np.linalg.inv(w * Ia + (1.0 - w) * Ib)))

    res = minimize_scalar(trace, bounds=(0.0, 1.0), method="bounded", options={"xatol": 1e-6})
    w = float(res.x)
    for edge in (0.0, 1.0):  # the optimum may sit on the boundary
        if trace(edge) < trace(w):
            w = edge
    P = np.linalg.inv(w * Ia + (1.0 - w) * Ib)
    return P @ (w * Ia @ xa + (1.0 - w) * Ib @ xb), P, w


def _at(o: ObjectState, t_now: float) -> tuple[np.ndarray, np.ndarray]:
    age = max(t_now - o.timestamp, 0.0)
    x = np.array([o.x + o.v * age * np.cos(o.yaw), o.y + o.v * age * np.sin(o.yaw), o.v])
    sp2 = o.sigma_pos**2 + (o.sigma_v * age) ** 2
    return x, np.diag([sp2, sp2, o.sigma_v**2])


def fuse_pair(a: ObjectState, b: ObjectState, t_now: float) -> ObjectState:
    """The CI fusion of two estimates of one road user, stamped t_now [s].

    The pose, speed and σ are the fused ones; the heading and size are those of the estimate
    with the smaller position σ, as is the lane prediction, shifted by the fused position
    change along the heading and with its σ(t) scaled by the ratio of the fused to its σ."""
    xa, Pa = _at(a, t_now)
    xb, Pb = _at(b, t_now)
    x, P, _ = covariance_intersection(xa, Pa, xb, Pb)
    base, xs = (a, xa) if Pa[0, 0] <= Pb[0, 0] else (b, xb)
    sigma_pos = float(np.sqrt(0.5 * (P[0, 0] + P[1, 1])))
    pred = base.prediction
    if pred is not None:
        age = max(t_now - base.timestamp, 0.0)
        shift = float(np.dot(x[:2] - xs[:2], [np.cos(base.yaw), np.sin(base.yaw)]))
        s0 = float(np.interp(age, pred.t, pred.sigma))
        scale = sigma_pos / s0 if s0 > 0 else 1.0
        tau = pred.t[pred.t >= age] - age
        mu = np.interp(tau + age, pred.t, pred.mu) + shift
        sig = np.maximum(np.interp(tau + age, pred.t, pred.sigma) * scale, 1e-3)
        pred = LanePrediction(pred.lane, tau, mu, sig) if tau.size >= 2 else None
    return replace(
        base, id=f"{a.id}+{b.id}", x=float(x[0]), y=float(x[1]), v=max(float(x[2]), 0.0),
        timestamp=float(t_now), sigma_pos=sigma_pos, sigma_v=float(np.sqrt(P[2, 2])),
        prediction=pred,
    )  # fmt: skip
