"""alter.envs.control.fast_opspace_matrices against robosuite's opspace_matrices."""

import numpy as np
import pytest
from robosuite.utils.control_utils import nullspace_torques, opspace_matrices

from alter.envs.control import OPSPACE_COND_MAX, fast_nullspace_torques, fast_opspace_matrices


def _spd(rng, n):
    a = rng.normal(size=(n, n))
    return a @ a.T + 0.5 * np.eye(n)


def _rel(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-300)


def _state(rng, n):
    return rng.normal(size=n), rng.normal(size=n), rng.normal(size=n)


@pytest.mark.parametrize("split", [True, False])
def test_fast_opspace_matrices_match_robosuite_on_random_systems(split):
    rng = np.random.default_rng(0)
    for _ in range(200):
        mass = _spd(rng, 7)
        jac = rng.normal(size=(6, 7))
        ref = opspace_matrices(mass, jac, jac[:3].copy(), jac[3:].copy())
        *got, fast = fast_opspace_matrices(mass, jac, split)
        assert fast
        names = ("lambda_full", "lambda_pos", "lambda_ori", "nullspace") if split else ("lambda_full",)
        for i, name in enumerate(names):
            assert _rel(got[i], ref[i]) < 1e-9, name
        assert _rel(got[3], ref[3]) < 1e-9
        q0, q, qd = _state(rng, 7)
        t_ref = nullspace_torques(mass, ref[3], q0, q, qd)
        t_got = fast_nullspace_torques(mass, got[3], q0, q, qd)
        assert _rel(t_got, t_ref) < 1e-9
        wrench = rng.normal(size=6)
        assert _rel(jac.T @ (got[0] @ wrench), jac.T @ (ref[0] @ wrench)) < 1e-9


def test_near_singular_jacobian_takes_robosuites_pinv_path():
    rng = np.random.default_rng(1)
    mass = _spd(rng, 7)
    jac = rng.normal(size=(6, 7))
    jac[5] = jac[4] + 1e-9 * rng.normal(size=7)  # two nearly parallel rows: a kinematic singularity
    ref = opspace_matrices(mass, jac, jac[:3].copy(), jac[3:].copy())
    *got, fast = fast_opspace_matrices(mass, jac, True)
    assert not fast
    for a, b in zip(got, ref, strict=True):
        assert np.array_equal(a, b)
    # a rank-deficient Jacobian (Cholesky of J M^-1 J^T fails) also falls back
    jac[5] = jac[4]
    *got, fast = fast_opspace_matrices(mass, jac, True)
    assert not fast
    ref = opspace_matrices(mass, jac, jac[:3].copy(), jac[3:].copy())
    for a, b in zip(got, ref, strict=True):
        assert np.array_equal(a, b)


def test_moderately_conditioned_jacobian_stays_fast_and_close():
    rng = np.random.default_rng(2)
    mass = _spd(rng, 7)
    u, _, vt = np.linalg.svd(rng.normal(size=(6, 7)))
    jac = u @ np.diag([1.0, 1.0, 0.5, 0.3, 0.1, 3e-3]) @ vt[:6]  # cond(J M^-1 J^T) ~ 1e5
    ref = opspace_matrices(mass, jac, jac[:3].copy(), jac[3:].copy())
    *got, fast = fast_opspace_matrices(mass, jac, True)
    assert fast and OPSPACE_COND_MAX > 1e5
    for a, b in zip(got, ref, strict=True):
        assert _rel(a, b) < 1e-9


def test_a_checkout_without_the_kernels_cache_is_told_that_they_compile(tmp_path):
    """The first env step of a fresh checkout compiles the kernels (~30 s); alter says so, once."""
    from alter.envs import control

    names = control.uncompiled_kernels(tmp_path)
    assert {"osc_law", "policy_torques", "fast_opspace_matrices"} <= set(names)
    assert "orientation_error" not in names  # robosuite's own kernels live in robosuite's cache
    for name in names[:-1]:
        (tmp_path / f"control.{name}-12.py311.nbi").touch()
    assert control.uncompiled_kernels(tmp_path) == names[-1:]
    (tmp_path / f"control.{names[-1]}-7.py311.nbi").touch()
    assert control.uncompiled_kernels(tmp_path) == []
