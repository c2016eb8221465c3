"""The point-contact wrench map's closed-form 3×3 algebra against the SVD + LAPACK reference."""

from __future__ import annotations

import numpy as np

from conftest import DEFAULT_YAML
from proprio.core.build import build_robot, build_wrench_map
from proprio.core.config import load_config
from proprio.estimator.wrench import WrenchMap, _sym3_eig_extremes


def reference_force(jl: np.ndarray, tau: np.ndarray, w_sqrt: np.ndarray, lambda_max_sq: float, eps: float) -> tuple[np.ndarray, float]:
    """The textbook computation: SVD for σ, weighted damped normal equations by np.linalg.solve."""
    s = np.linalg.svd(jl, compute_uv=False)
    smin = float(s[-1])
    lam_sq = lambda_max_sq * (1.0 - (smin / eps) ** 2) if smin < eps else 0.0
    jw = jl * w_sqrt
    a = jw @ jw.T + lam_sq * np.eye(3)
    return np.linalg.solve(a, jw @ (tau * w_sqrt)), float(s[0] / smin) if smin > 0 else float("inf")


def test_symmetric_3x3_extreme_eigenvalues_match_lapack() -> None:
    rng = np.random.default_rng(0)
    for k in range(2000):
        m = rng.normal(size=(3, 6)) * rng.uniform(1e-3, 10.0, (3, 1))
        if k % 4 == 0:
            m[2] = m[0] * 0.5 + m[1] * 1e-4 * rng.normal()  # near rank 2
        a = m @ m.T
        hi, lo = _sym3_eig_extremes(a[0, 0], a[0, 1], a[0, 2], a[1, 1], a[1, 2], a[2, 2])
        ev = np.linalg.eigvalsh(a)
        assert abs(hi - ev[-1]) <= 1e-12 * ev[-1] and abs(lo - ev[0]) <= 1e-10 * ev[-1], (hi, lo, ev)
    assert _sym3_eig_extremes(2.0, 0.0, 0.0, 5.0, 0.0, 1.0) == (5.0, 1.0)  # diagonal
    assert _sym3_eig_extremes(3.0, 0.0, 0.0, 3.0, 0.0, 3.0) == (3.0, 3.0)


def test_force_map_equals_the_svd_reference_on_the_arm() -> None:
    cfg = load_config(DEFAULT_YAML)
    robot = build_robot(cfg)
    wm = build_wrench_map(cfg, robot)
    assert isinstance(wm, WrenchMap) and wm.mode == "force"
    rng = np.random.default_rng(1)
    lo, hi, _ = robot.limits()
    data = robot.new_data()
    for k in range(500):
        q = rng.uniform(lo, hi)
        if k % 5 == 0:
            q[2] = rng.normal(0.0, 1e-3)  # the elbow nearly straight: singular, damped
        tau = rng.normal(0.0, 50.0, robot.nv)
        assert wm.update(q, tau)
        jl = robot.frame_jacobian(data, q, robot.tip_frame_id)[:3]
        f_ref, cond_ref = reference_force(jl, tau, wm.w_sqrt, wm.lambda_max_sq, wm.eps)
        np.testing.assert_allclose(wm.wrench[:3], f_ref, rtol=1e-9, atol=1e-9 * max(1.0, float(np.abs(f_ref).max())))
        assert wm.wrench[3:].tolist() == [0.0, 0.0, 0.0]
        if cond_ref < 1e6:
            assert abs(wm.condition - cond_ref) <= 1e-6 * cond_ref, (wm.condition, cond_ref)
        else:
            assert wm.condition > 1e5
    # NaN in: refused, zeroed
    assert not wm.update(q, np.full(robot.nv, np.nan)) and wm.wrench.tolist() == [0.0] * 6
