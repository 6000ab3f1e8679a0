"""Basis container and POD / POD-adjoint."""
import numpy as np
import problems
import pytest

import reduction
from reduction import Basis


@pytest.fixture(scope="module")
def linear():
    return problems.advection_diffusion()


@pytest.fixture(scope="module")
def linear_run(linear):
    return reduction.snapshot_trajectory(linear)


# -- Basis ------------------------------------------------------------------------------
def test_basis_from_vectors_checks_biorthogonality(rng):
    Q, _ = np.linalg.qr(rng.standard_normal((10, 3)))
    b = Basis.from_vectors(Q)
    assert b.galerkin and b.rank == 3 and b.n == 10
    with pytest.raises(ValueError, match="orthonormalize"):
        Basis.from_vectors(2 * Q)
    W = Q + 0.1 * rng.standard_normal(Q.shape)
    with pytest.raises(ValueError, match="rescale W"):
        Basis.from_vectors(Q, W)
    Wb = W @ np.linalg.inv(Q.T @ W)
    b2 = Basis.from_vectors(Q, Wb.T.T)
    assert not b2.galerkin and b2.biorthogonality_error() < 1e-12


def test_basis_reduce_lift_truncate_and_immutability(rng):
    Q, _ = np.linalg.qr(rng.standard_normal((8, 4)))
    b = Basis.from_vectors(Q, rank=2)
    assert b.V.shape == (8, 2) and b.available == 4
    X = rng.standard_normal((5, 8))
    np.testing.assert_allclose(b.reduce(X), X @ Q[:, :2])
    np.testing.assert_allclose(b.lift(b.reduce(X[0])), Q[:, :2] @ Q[:, :2].T @ X[0])
    t = b.truncate(4)
    assert t.rank == 4 and t.trial is b.trial  # same computation, no copy
    with pytest.raises(ValueError, match="rank=5 exceeds the 4"):
        b.truncate(5)
    with pytest.raises(ValueError, match="rank=0 must be at least 1"):
        b.truncate(0)
    with pytest.raises(TypeError, match="rank must be an int"):
        b.truncate(2.0)
    with pytest.raises(ValueError):
        b.V[0, 0] = 1.0  # read-only
    with pytest.raises(ValueError, match=r"shape \(8,\) or \(N, 8\)"):
        b.reduce(np.zeros((3, 7)))


# -- POD --------------------------------------------------------------------------------
def test_pod_orthonormal_and_input_unchanged(rng):
    S = rng.standard_normal((40, 12)) @ np.diag(0.5 ** np.arange(12))
    S0 = S.copy()
    b = reduction.pod_from_snapshots(S, 5)
    assert np.array_equal(S, S0)
    np.testing.assert_allclose(b.V.T @ b.V, np.eye(5), atol=1e-13)
    assert b.W is b.V or np.array_equal(b.W, b.V)
    np.testing.assert_allclose(b.values, np.linalg.svd(S, compute_uv=False), rtol=1e-12)
    # leading vectors span the leading left singular space of S'
    U = np.linalg.svd(S.T)[0][:, :5]
    np.testing.assert_allclose(np.abs(U.T @ b.V), np.eye(5), atol=1e-10)


def test_pod_energy_criterion_picks_right_rank():
    rng = np.random.default_rng(1)
    U, _ = np.linalg.qr(rng.standard_normal((20, 6)))
    Z, _ = np.linalg.qr(rng.standard_normal((50, 6)))
    s = np.array([10.0, 5.0, 1.0, 0.1, 0.01, 0.001])
    S = (U * s) @ Z.T  # (20, 50) -> snapshots as rows (50, 20)
    energy = s**2 / np.sum(s**2)
    neglected = 1 - np.cumsum(energy)  # after rank l = 1..6
    for l in range(1, 5):
        tol = 0.5 * (neglected[l - 1] + neglected[l - 2]) if l > 1 else 0.5 * (1 + neglected[0])
        assert reduction.pod_from_snapshots(S.T, energy_tol=tol).rank == l
    assert reduction.pod_from_snapshots(S.T, energy_tol=neglected[2] * 1.0001).rank == 3
    with pytest.raises(TypeError, match="exactly one of rank"):
        reduction.pod_from_snapshots(S.T)
    with pytest.raises(TypeError, match="exactly one of rank"):
        reduction.pod_from_snapshots(S.T, 2, energy_tol=0.1)
    with pytest.raises(ValueError, match="energy_tol"):
        reduction.pod_from_snapshots(S.T, energy_tol=1.5)


def test_pod_bad_input():
    with pytest.raises(ValueError, match="all zero"):
        reduction.pod_from_snapshots(np.zeros((5, 3)), 1)
    with pytest.raises(ValueError, match="shape \\(K, n\\)"):
        reduction.pod_from_snapshots(np.zeros(5), 1)
    S = np.random.default_rng(0).standard_normal((4, 10))  # rank 4
    with pytest.raises(ValueError, match="rank=5 exceeds the 4"):
        reduction.pod_from_snapshots(S, 5)
    with pytest.raises(ValueError, match="at least 1"):
        reduction.pod_from_snapshots(S, 0)


def test_pod_of_problem_uses_paper_snapshots(linear, linear_run):
    b = reduction.pod(linear, 4, trajectory=linear_run)
    assert b.method == "POD" and b.rank == 4 and b.n == linear.n
    assert linear_run.t[-1] == pytest.approx(2 * np.pi, abs=1e-3)
    np.testing.assert_allclose(linear_run.u[:, 0], np.sin(linear_run.t), atol=1e-14)
    np.testing.assert_allclose(b.V.T @ b.V, np.eye(4), atol=1e-12)
    assert b.info["snapshots"] == len(linear_run.t)
    # same as POD of the raw snapshot matrix
    b2 = reduction.pod_from_snapshots(linear_run.y, 4)
    np.testing.assert_allclose(b.V, b2.V)
    with pytest.raises(ValueError, match="rank=62 exceeds"):
        reduction.pod(linear, 62, trajectory=linear_run)
    with pytest.raises(ValueError, match="not one of the problem's initial states"):
        reduction.pod(linear, 2, x0="nope")


def test_pod_adjoint_snapshot_sets(linear, linear_run):
    adj = reduction.pod_adjoint(linear, 4, trajectory=linear_run)
    assert adj.method == "PODadj" and adj.info["snapshot_set"] == "adjoint"
    p = adj.info["adjoint"].p
    np.testing.assert_allclose(adj.V, reduction.pod_from_snapshots(p, 4).V)
    comb = reduction.pod_adjoint(
        linear, 4, trajectory=linear_run, adjoint=adj.info["adjoint"], snapshots="combined"
    )
    Y = linear_run.y
    S = np.vstack([Y / np.linalg.norm(Y), p / np.linalg.norm(p)])
    np.testing.assert_allclose(comb.V, reduction.pod_from_snapshots(S, 4).V)
    np.testing.assert_allclose(comb.V.T @ comb.V, np.eye(4), atol=1e-12)
    # the adjoint basis captures the output direction better than the state POD basis
    c = linear.linearize().C[0]
    pod_basis = reduction.pod(linear, 2, trajectory=linear_run)
    captured = lambda b: np.linalg.norm(b.truncate(2).V.T @ c) / np.linalg.norm(c)  # noqa: E731
    assert captured(adj) > captured(pod_basis)
    with pytest.raises(ValueError, match=r"snapshots must be one of \['adjoint', 'combined'\]"):
        reduction.pod_adjoint(linear, 4, trajectory=linear_run, snapshots="state")
    short = reduction.snapshot_trajectory(linear, T=0.1)
    with pytest.raises(ValueError, match="pass the adjoint computed along this trajectory"):
        reduction.pod_adjoint(linear, 2, trajectory=short, adjoint=adj.info["adjoint"])
    other = problems.advection_diffusion(n=21)
    with pytest.raises(ValueError, match="trajectory has states of size 61"):
        reduction.pod(other, 2, trajectory=linear_run)


# -- integrator choice, large models, provenance ------------------------------------------
def test_paper_snapshot_run_stays_explicit_euler(linear):
    b = reduction.pod(linear, 2)
    assert b.info["integrator"] == "euler" and b.info["trajectory"].method == "euler"
    assert "within explicit Euler's stability limit 0.00225" in b.info["integrator_reason"]


def test_pod_adjoint_switches_to_radau_where_euler_is_unstable():
    # n = 301: explicit Euler's limit is about 1e-4 < dt = 1e-3, so 'auto' picks Radau and
    # stores at most max_snapshots + 1 snapshots
    p = problems.advection_diffusion(n=301)
    b = reduction.pod_adjoint(p, 4, max_snapshots=100)
    assert b.info["integrator"] == "radau"
    assert "exceeds 0.95 times explicit Euler's stability limit 0.000106" in b.info["integrator_reason"]
    assert b.info["snapshots"] == 101 and b.info["adjoint"].method == "radau"
    np.testing.assert_allclose(b.V.T @ b.V, np.eye(4), atol=1e-12)
    # twice the snapshots give the same leading subspace (the thinning costs little accuracy)
    b2 = reduction.pod_adjoint(p, 4, max_snapshots=200)
    sines = np.sqrt(np.clip(1 - np.linalg.svd(b.V[:, :2].T @ b2.V[:, :2], compute_uv=False) ** 2, 0, 1))
    assert sines.max() < 1e-3  # quadrature of the time correlation: O(spacing^2)
    with pytest.raises(ValueError, match=r"method must be one of \['auto', 'euler', 'radau', 'bdf'\]"):
        reduction.pod(p, 2, method="rk4")
    with pytest.raises(ValueError, match="max_snapshots=0 must be a positive int"):
        reduction.pod(p, 2, max_snapshots=0)


def test_pod_refuses_a_trajectory_of_another_problem(linear):
    other = problems.allen_cahn()  # same n = 61
    run = reduction.snapshot_trajectory(other, T=0.1)
    with pytest.raises(ValueError, match="simulated with problem 'allen_cahn'"):
        reduction.pod(linear, 2, trajectory=run)
    with pytest.raises(ValueError, match="simulated with problem 'allen_cahn'"):
        reduction.pod_adjoint(linear, 2, trajectory=run)
