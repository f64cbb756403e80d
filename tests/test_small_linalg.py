"""The fixed-order small linear algebra against numpy (values to rounding, and exact properties)."""

from __future__ import annotations

import numpy as np
import pytest

from eddy_gym.kernels import small_linalg as sl

SIZES = [1, 2, 3, 5, 7, 8]


def _rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


@pytest.mark.parametrize("n", SIZES)
def test_products_equal_numpy(n: int) -> None:
    rng = _rng(n)
    a, b = rng.normal(size=(n, n + 1)), rng.normal(size=(n + 1, 4))
    x, y = rng.normal(size=n + 1), rng.normal(size=n)
    p = rng.normal(size=(n + 1, n + 1))
    np.testing.assert_allclose(sl.dot(x, x), x @ x, rtol=1e-13)
    np.testing.assert_allclose(sl.matvec(a, x), a @ x, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(sl.vecmat(y, a), y @ a, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(sl.matmul(a, b), a @ b, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(sl.matmul_bt(a, b.T), a @ b, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(sl.sandwich(a, p), a @ p @ a.T, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(sl.quad_form(x, p), x @ p @ x, rtol=1e-12, atol=1e-13)
    # views (a transpose, a slice) are read as numpy reads them
    np.testing.assert_allclose(sl.matmul(a.T, a), a.T @ a, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(sl.matvec(p[:, :n], y), p[:, :n] @ y, rtol=1e-12, atol=1e-14)


def test_sums_run_in_index_order() -> None:
    # 1e16 + 1 - 1e16 is 0 in left-to-right order and 1 in any order that adds the 1s first
    x = np.array([1e16, 1.0, 1.0, -1e16])
    assert sl.dot(x, np.ones(4)) == ((1e16 + 1.0) + 1.0) - 1e16
    a = x[None, :]
    assert sl.matvec(a, np.ones(4))[0] == sl.dot(x, np.ones(4))


@pytest.mark.parametrize("n", SIZES)
def test_solve_and_inverse(n: int) -> None:
    rng = _rng(10 + n)
    a = rng.normal(size=(n, n)) + n * np.eye(n)
    b = rng.normal(size=n)
    np.testing.assert_allclose(sl.solve(a, b), np.linalg.solve(a, b), rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(sl.inv(a), np.linalg.inv(a), rtol=1e-11, atol=1e-13)
    # a zero leading pivot needs the row exchange
    perm = np.eye(n)[::-1]
    np.testing.assert_allclose(sl.solve(perm, b), b[::-1], rtol=0, atol=0)


def test_solve_refuses_a_singular_matrix() -> None:
    with pytest.raises(ZeroDivisionError, match="singular"):
        sl.solve(np.zeros((3, 3)), np.ones(3))


@pytest.mark.parametrize("n", SIZES)
def test_symmetric_eigendecomposition(n: int) -> None:
    rng = _rng(20 + n)
    m = rng.normal(size=(n, n))
    a = m + m.T
    vals, vecs = sl.sym_eigh(a)
    ref = np.linalg.eigvalsh(a)
    np.testing.assert_allclose(vals, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    assert np.all(np.diff(vals) >= 0)
    np.testing.assert_allclose(vecs.T @ vecs, np.eye(n), atol=1e-13)
    np.testing.assert_allclose(a @ vecs, vecs * vals, atol=1e-12 * np.abs(ref).max())


def test_eigh_of_diagonal_and_repeated_eigenvalues() -> None:
    vals, vecs = sl.sym_eigh(np.diag([3.0, -1.0, 2.0]))
    np.testing.assert_array_equal(vals, [-1.0, 2.0, 3.0])
    np.testing.assert_array_equal(np.abs(vecs), np.eye(3)[:, [1, 2, 0]])
    a = np.ones((4, 4))  # eigenvalues 0, 0, 0, 4
    vals, vecs = sl.sym_eigh(a)
    np.testing.assert_allclose(vals, [0, 0, 0, 4], atol=1e-14)
    np.testing.assert_allclose(a @ vecs, vecs * vals, atol=1e-13)


def test_eigh_orders_ties_as_a_stable_sort() -> None:
    """Equal eigenvalues keep their diagonal order (numpy's stable argsort), so the vectors'
    columns, and every number computed from them, do not depend on the sort."""
    d = np.array([2.0, 1.0, 2.0, 1.0, -3.0])
    vals, vecs = sl.sym_eigh(np.diag(d))
    order = np.argsort(d, kind="mergesort")
    np.testing.assert_array_equal(vals, d[order])
    np.testing.assert_array_equal(vecs, np.eye(5)[:, order])
    d = np.array([0.0, np.nan, 1.0, -0.0])  # NaN sorts last, and -0.0 ties with 0.0, as in numpy
    vals, vecs = sl.sym_eigh(np.diag(d))
    order = np.argsort(d, kind="mergesort")
    np.testing.assert_array_equal(vals, d[order])
    np.testing.assert_array_equal(vecs, np.eye(4)[:, order])


@pytest.mark.parametrize("shift", [-1.0, 0.0, 0.5, 0.99, 1.01, 2.5])
def test_cholesky_test_is_the_smallest_eigenvalue_above_the_shift(shift: float) -> None:
    rng = _rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(5, 5)))
    a = q @ np.diag([1.0, 1.5, 2.0, 3.0, 4.0]) @ q.T
    assert sl.cholesky_ok(a, shift) == (shift < 1.0)
