"""Finite-difference building blocks against hand-built matrices."""
import numpy as np
import pytest

import problems as pr


def hand_second(n, h):
    D = np.zeros((n, n))
    for i in range(n):
        D[i, i] = -2.0
        if i > 0:
            D[i, i - 1] = 1.0
        if i < n - 1:
            D[i, i + 1] = 1.0
    return D / h**2


def test_mesh1d_nodes():
    mesh = pr.Mesh1D.dirichlet(-1.0, 1.0, 61)
    assert mesh.h == pytest.approx(2.0 / 62)
    np.testing.assert_allclose(mesh.x, -1.0 + mesh.h * np.arange(1, 62), atol=1e-15)
    assert mesh.points.shape == (61, 1)


@pytest.mark.parametrize("n", [3, 7, 61])
def test_second_derivative_equals_hand_built(n):
    mesh = pr.Mesh1D.dirichlet(0.0, 2.0, n)
    np.testing.assert_allclose(mesh.second_derivative().full(), hand_second(n, mesh.h), atol=1e-12, rtol=0)


def test_first_derivatives_equal_hand_built():
    n = 9
    mesh = pr.Mesh1D.dirichlet(-1.0, 1.0, n)
    h = mesh.h
    back = (np.eye(n) - np.eye(n, k=-1)) / h
    fwd = (np.eye(n, k=1) - np.eye(n)) / h
    cen = (np.eye(n, k=1) - np.eye(n, k=-1)) / (2 * h)
    for scheme, ref in [("backward", back), ("forward", fwd), ("central", cen)]:
        np.testing.assert_allclose(mesh.first_derivative(scheme=scheme).full(), ref, atol=1e-12, rtol=0)
    np.testing.assert_allclose(mesh.upwind_derivative(2.0).full(), back, atol=1e-12, rtol=0)
    np.testing.assert_allclose(mesh.upwind_derivative(-2.0).full(), fwd, atol=1e-12, rtol=0)


def test_second_derivative_is_second_order():
    # Max error of D2 sin(pi x) on (0, 1) against -pi^2 sin(pi x); fitted slope 2.
    errs, hs = [], []
    for n in [15, 31, 63, 127]:
        mesh = pr.Mesh1D.dirichlet(0.0, 1.0, n)
        w = np.sin(np.pi * mesh.x)
        errs.append(np.abs(mesh.second_derivative().full() @ w + np.pi**2 * w).max())
        hs.append(mesh.h)
    slope = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert slope == pytest.approx(2.0, abs=0.05)


def test_indicator_and_weights():
    mesh = pr.Mesh1D.dirichlet(-1.0, 1.0, 61)
    b = mesh.indicator(-0.5, -0.1)
    x = mesh.x
    np.testing.assert_array_equal(b, ((x >= -0.5) & (x <= -0.1)).astype(float))
    assert b.shape == (61,)
    c = mesh.average_weights(0.1, 0.6)
    assert c.shape == (1, 61)
    np.testing.assert_allclose(c[0], mesh.h * ((x >= 0.1) & (x <= 0.6)) / 0.5, atol=1e-15)
    # the integral weights integrate a smooth function vanishing at the boundary to O(h^2)
    w = 1 - x**2
    assert (mesh.integral_weights() @ w)[0] == pytest.approx(4.0 / 3.0, rel=1e-3)


def test_laplacian_2d_equals_hand_built():
    mesh = pr.Mesh2D.dirichlet((0.0, 1.0), (0.0, 2.0), (4, 5))
    nx, ny = mesh.shape
    hx, hy = mesh.h
    L = np.zeros((mesh.n, mesh.n))
    for j in range(ny):
        for i in range(nx):
            k = i + nx * j
            L[k, k] = -2 / hx**2 - 2 / hy**2
            if i > 0:
                L[k, k - 1] = 1 / hx**2
            if i < nx - 1:
                L[k, k + 1] = 1 / hx**2
            if j > 0:
                L[k, k - nx] = 1 / hy**2
            if j < ny - 1:
                L[k, k + nx] = 1 / hy**2
    np.testing.assert_allclose(mesh.laplacian().full(), L, atol=1e-12, rtol=0)
    pts = mesh.points
    assert pts.shape == (20, 2)
    np.testing.assert_allclose(pts[1] - pts[0], [hx, 0.0])
    np.testing.assert_allclose(pts[nx] - pts[0], [0.0, hy])


def test_indicator_and_average_2d():
    mesh = pr.Mesh2D.dirichlet((0.0, 1.0), (0.0, 1.0), (9, 9))
    ind = mesh.indicator((0.2, 0.5), (0.2, 0.5))
    pts = mesh.points
    inside = (pts[:, 0] >= 0.2 - 1e-12) & (pts[:, 0] <= 0.5 + 1e-12) & (pts[:, 1] >= 0.2 - 1e-12) & (pts[:, 1] <= 0.5 + 1e-12)
    np.testing.assert_array_equal(ind, inside.astype(float))
    c = mesh.average_weights((0.0, 1.0), (0.0, 1.0))
    w = np.sin(np.pi * pts[:, 0]) * np.sin(np.pi * pts[:, 1])  # mean 4 / pi^2
    # rectangle (= trapezoidal) rule: relative error about 2 * pi^2 h^2 / 12 = 1.6 %
    assert (c @ w)[0] == pytest.approx(4 / np.pi**2, rel=2 * np.pi**2 * 0.1**2 / 12 * 1.05)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: pr.Mesh1D.dirichlet(1.0, 1.0, 10), "empty or inverted"),
        (lambda: pr.Mesh1D.dirichlet(1.0, -1.0, 10), "empty or inverted"),
        (lambda: pr.Mesh1D.dirichlet(-1.0, 1.0, 2), "n=2"),
        (lambda: pr.Mesh1D.dirichlet(-1.0, 1.0, 5).indicator(0.3, 0.2), "subinterval"),
        (lambda: pr.Mesh1D.dirichlet(-1.0, 1.0, 5).indicator(0.01, 0.02), "contains no node"),
        (lambda: pr.Mesh1D.dirichlet(-1.0, 1.0, 5).first_derivative(scheme="upwnd"), "scheme must be one of"),
        (lambda: pr.Mesh2D.dirichlet((0, 1), (1, 0), (4, 4)), "y_interval"),
        (lambda: pr.Mesh2D.dirichlet((0, 1), (0, 1), (4, 2)), r"shape\[1\]"),
    ],
)
def test_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_n_must_be_int():
    with pytest.raises(TypeError, match="n must be an int"):
        pr.Mesh1D.dirichlet(-1.0, 1.0, 10.5)


# -- Neumann and Robin boundaries ---------------------------------------------------------


def _eigenvalues(D):
    return np.sort(np.linalg.eigvals(D.full()).real)[::-1]  # 0 > mu_0 > mu_1 > ...


@pytest.mark.parametrize("n", [5, 17, 40])
def test_neumann_second_derivative_has_the_exact_discrete_spectrum(n):
    # Ghost-point Neumann D2 on [0, 1], nodes 0, h, ..., 1 (h = 1 / (n - 1)): eigenvectors
    # cos(k pi x_i), eigenvalues -(4 / h^2) sin^2(k pi h / 2), k = 0..n-1 (0 for the constant).
    mesh = pr.Mesh1D.neumann(0.0, 1.0, n)
    h = 1.0 / (n - 1)
    assert mesh.h == pytest.approx(h) and mesh.x[0] == 0.0 and mesh.x[-1] == pytest.approx(1.0)
    exact = -4 / h**2 * np.sin(np.arange(n) * np.pi * h / 2) ** 2
    np.testing.assert_allclose(_eigenvalues(mesh.second_derivative()), exact, atol=1e-8 / h**2)


def test_mixed_neumann_dirichlet_spectrum():
    # w_x(0) = 0, w(1) = 0: unknowns at 0, h, ..., 1 - h (h = 1 / n), eigenvalues
    # -(4 / h^2) sin^2((2k + 1) pi h / 4), the discrete (k + 1/2)^2 pi^2.
    n = 12
    mesh = pr.Mesh1D.with_boundaries(0.0, 1.0, n, left="neumann")
    h = 1.0 / n
    assert mesh.h == pytest.approx(h) and mesh.x[-1] == pytest.approx(1.0 - h)
    exact = -4 / h**2 * np.sin((2 * np.arange(n) + 1) * np.pi * h / 4) ** 2
    np.testing.assert_allclose(_eigenvalues(mesh.second_derivative()), exact, rtol=1e-10)


def test_robin_first_eigenvalue_converges_at_second_order():
    # -w'' = s^2 w, w'(0) = alpha w(0), w'(1) = -alpha w(1): tan s = 2 alpha s / (s^2 - alpha^2).
    import scipy.optimize

    alpha = 2.0
    s = scipy.optimize.brentq(lambda s: (s**2 - alpha**2) * np.sin(s) - 2 * alpha * s * np.cos(s), 0.5, 3.0)
    errs, hs = [], []
    for n in [11, 21, 41, 81]:
        mesh = pr.Mesh1D.with_boundaries(0.0, 1.0, n, left=pr.Boundary.robin(alpha),
                                         right=pr.Boundary.robin(alpha))
        errs.append(abs(_eigenvalues(mesh.second_derivative())[0] + s**2))
        hs.append(mesh.h)
    slope = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert slope == pytest.approx(2.0, abs=0.1)
    assert errs[-1] < 1e-3 * s**2


def test_neumann_laplacian_2d_spectrum_and_mass():
    # Zero flux on [0, 1] x [0, 2]: eigenvalues -(4/hx^2) sin^2(i pi hx / 2) - (4/hy^2) sin^2(j pi hy / 4).
    mesh = pr.Mesh2D.neumann((0.0, 1.0), (0.0, 2.0), (6, 7))
    (hx, hy), (nx, ny) = mesh.h, mesh.shape
    assert (hx, hy) == (pytest.approx(0.2), pytest.approx(2.0 / 6))
    lx = -4 / hx**2 * np.sin(np.arange(nx) * np.pi * hx / 2) ** 2
    ly = -4 / hy**2 * np.sin(np.arange(ny) * np.pi * hy / 4) ** 2
    exact = np.sort((lx[None, :] + ly[:, None]).ravel())[::-1]
    np.testing.assert_allclose(_eigenvalues(mesh.laplacian()), exact, atol=1e-9)
    # The trapezoidal weights integrate the constant exactly and are conserved by the flow:
    # c' L = 0 (zero flux means no mass leaves the domain).
    c = mesh.integral_weights()
    assert c.sum() == pytest.approx(2.0)
    np.testing.assert_allclose(c @ mesh.laplacian().full(), 0.0, atol=1e-10)
    assert mesh.points[0].tolist() == [0.0, 0.0] and mesh.points[-1] == pytest.approx([1.0, 2.0])


def test_neumann_first_derivative_vanishes_at_zero_flux_ends():
    mesh = pr.Mesh1D.neumann(0.0, 1.0, 9)
    D = mesh.first_derivative(scheme="central").full()
    w = np.cos(np.pi * mesh.x)
    np.testing.assert_allclose((D @ w)[[0, -1]], 0.0, atol=1e-12)


@pytest.mark.parametrize(
    "call, exc, match",
    [
        (lambda: pr.Boundary("robbin"), ValueError, r"kind must be one of \['dirichlet', 'neumann', 'robin'\]"),
        (lambda: pr.Boundary("neumann", 1.0), ValueError, r"Boundary.robin\(1.0\)"),
        (lambda: pr.Boundary.robin(float("nan")), ValueError, "alpha=nan must be finite"),
        (lambda: pr.Mesh1D.with_boundaries(0, 1, 5, left="robin"), TypeError, r"Boundary.robin\(alpha\)"),
        (lambda: pr.Mesh2D.with_boundaries((0, 1), (0, 1), (4, 4), top=3), TypeError, "top must be"),
    ],
)
def test_bad_boundaries(call, exc, match):
    with pytest.raises(exc, match=match):
        call()
