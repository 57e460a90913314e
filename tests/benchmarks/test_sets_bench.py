"""hdmpc.sets against tulip `polytope` (PyPI `polytope`, the `bench` extra) for the operations it
has: vertex enumeration (`extreme`), hull of points (`qhull`), redundancy removal (`reduce`); the
support LP against scipy's `linprog` (HiGHS). pytope is not used: its pycddlib dependency does not
build here. Minkowski sum, Pontryagin difference and mRPI have no tulip counterpart and are timed
alone. Skipped by default (addopts has --benchmark-skip)."""

import numpy as np
import pytest

from hdmpc.sets import Polytope, Zonotope, mrpi_outer

pc = pytest.importorskip("polytope")
linprog = pytest.importorskip("scipy.optimize").linprog


def _random_polytope(n=3, m=30, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(m, n))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    return a, rng.uniform(0.5, 1.0, m)


@pytest.fixture(scope="module")
def hrep():
    return _random_polytope()


def test_support_hdmpc(benchmark, hrep):
    p = Polytope(*hrep)
    benchmark(p.support, np.array([1.0, 0.5, -0.2]))


def test_support_scipy_linprog(benchmark, hrep):
    a, b = hrep
    benchmark(lambda: -linprog(-np.array([1.0, 0.5, -0.2]), A_ub=a, b_ub=b, bounds=(None, None)).fun)


def test_vertices_hdmpc(benchmark, hrep):
    p = Polytope(*hrep)
    benchmark(p.vertices)


def test_vertices_tulip(benchmark, hrep):
    benchmark(pc.extreme, pc.Polytope(*hrep))


def test_hull_hdmpc(benchmark):
    pts = np.random.default_rng(1).normal(size=(60, 3))
    benchmark(Polytope.from_vertices, pts)


def test_hull_tulip(benchmark):
    pts = np.random.default_rng(1).normal(size=(60, 3))
    benchmark(pc.qhull, pts)


def test_reduce_hdmpc(benchmark, hrep):
    benchmark(Polytope(*hrep).remove_redundancy)


def test_reduce_tulip(benchmark, hrep):
    benchmark(pc.reduce, pc.Polytope(*hrep))


def test_minkowski_sum_hdmpc(benchmark):
    p = Polytope.from_vertices(np.random.default_rng(2).normal(size=(12, 2)))
    q = Polytope.from_vertices(np.random.default_rng(3).normal(size=(8, 2)))
    benchmark(p.minkowski_sum, q)


def test_pontryagin_difference_hdmpc(benchmark, hrep):
    p = Polytope(*hrep)
    q = Polytope.from_box(-0.05 * np.ones(3), 0.05 * np.ones(3))
    benchmark(p.pontryagin_difference, q)


RKKM05_A = np.array([[-0.17, -0.03], [-1.17, -0.03]])


def test_mrpi_outer_polytope_w(benchmark):
    benchmark(mrpi_outer, RKKM05_A, Polytope.from_box([-1, -1], [1, 1]), 5e-5)


def test_mrpi_outer_zonotope_w(benchmark):
    benchmark(mrpi_outer, RKKM05_A, Zonotope(np.zeros(2), np.eye(2)), 5e-5)
