"""Geometry helpers of the labeller: robust fit, pooled moments, curvature, noise estimate, NDT cells."""
import numpy as np
import pytest

from planesegnet.data.rgbd import Intrinsics
from planesegnet.labelling.geometry import (DepthNoise, block_mean_2x2, eigen_batch, estimate_depth_noise,
                                            fit_plane_irls, group_by_label, plane_from_moments,
                                            quadratic_curvature)
from planesegnet.labelling.ndt_ransac import NDTRansacParams, compute_cells, prepare_depth

# numerically sensitive: closed-form eigen-decomposition, robust fits (numpy SIMD paths); `make test` reruns
# these tests with the kernels capped to AVX2 (Makefile)
pytestmark = pytest.mark.numeric


def _plane_points(n_pts, rng, normal=(0.3, -0.2, -1.0), offset=2.0, noise=0.005):
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    e1 = np.cross(n, [1, 0, 0]); e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    uv = rng.uniform(-1, 1, (n_pts, 2))
    pts = -offset * n + uv[:, :1] * e1 + uv[:, 1:] * e2 + rng.normal(0, noise, (n_pts, 1)) * n
    return pts, np.r_[n, offset]


def test_irls_ignores_gross_outliers():
    rng = np.random.default_rng(0)
    pts, truth = _plane_points(2000, rng)
    pts[:300] += rng.uniform(0.2, 0.8, (300, 3))  # 15 % outliers, all off the plane
    plane, w = fit_plane_irls(pts, sigma_m=0.005)
    if truth[3] * plane[3] < 0:
        truth = -truth
    assert np.degrees(np.arccos(abs(plane[:3] @ truth[:3]))) < 0.5
    assert plane[3] == pytest.approx(truth[3], abs=0.005) and plane[3] >= 0
    assert w[:300].mean() < 0.05 < 0.5 < w[300:].mean()
    with pytest.raises(ValueError):
        fit_plane_irls(pts[:2], sigma_m=0.01)


def test_pooled_moments_equal_a_direct_fit():
    rng = np.random.default_rng(1)
    pts, _ = _plane_points(900, rng, noise=0.01)
    groups = np.array_split(pts, 9)
    counts = np.array([len(g) for g in groups], float)
    means = np.stack([g.mean(0) for g in groups])
    covs = np.stack([np.cov(g.T, bias=True) for g in groups])
    plane, _ = plane_from_moments(counts, means, covs)
    direct, _ = fit_plane_irls(pts, sigma_m=1e6, iterations=1)  # huge scale: plain least squares
    assert np.allclose(plane, direct, atol=1e-9)


def test_curvature_of_sphere_and_plane():
    rng = np.random.default_rng(2)
    flat, truth = _plane_points(3000, rng, noise=0.002)
    k_flat, se_flat, _, rms_flat = quadratic_curvature(flat, truth, np.full(len(flat), 1 / 0.002 ** 2))
    assert k_flat < 4 * se_flat + 0.05 and rms_flat == pytest.approx(1.0, abs=0.1)  # residuals in σ
    # a cap of a sphere of radius 0.5 m seen from the front
    R = 0.5
    uv = rng.uniform(-0.2, 0.2, (3000, 2))
    z = 2.0 - np.sqrt(R * R - (uv ** 2).sum(1)) + R
    cap = np.c_[uv, z]
    tangent = np.array([0, 0, -1.0, 2.0])
    k, se, half, _ = quadratic_curvature(cap, tangent)
    assert k == pytest.approx(1 / R, rel=0.1) and k > 10 * se and 0.19 < half < 0.29  # any direction: a sphere


def test_noise_estimate_recovers_quadratic_model():
    rng = np.random.default_rng(3)
    h, w = 240, 320
    v, u = np.mgrid[:h, :w]
    z = 1.5 + 2.5 * v / h  # a floor-like ramp from 1.5 to 4 m
    b = 0.003
    noisy = (z + rng.standard_normal(z.shape) * b * z * z).astype(np.float32)
    est = estimate_depth_noise(noisy)
    assert est == pytest.approx(b, rel=0.15)
    assert estimate_depth_noise(np.zeros((20, 20), np.float32)) is None
    assert DepthNoise(0.001, 0.002).sigma(2.0) == pytest.approx(0.009)


def test_cells_are_planar_on_a_plane_and_not_across_a_step():
    h, w = 128, 128
    f = 120.0
    z = np.full((h, w), 2.0, np.float32)
    z[:, 64:] = 2.3  # a 30 cm depth step down the middle
    params = NDTRansacParams(noise_quadratic_per_m=0.001)
    cells = compute_cells(prepare_depth(z, params), Intrinsics(f, f, 63.5, 63.5), params)
    # each half is one 64-px unit (coarsest level), nothing straddles the step
    assert (cells.level == 3).sum() == 4 and (cells.unit_of_base >= 0).all()
    assert np.allclose(np.abs(cells.normal[:, 2]), 1.0, atol=1e-3)


def test_batched_eigen_decomposition_matches_eigh():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 3, 3))
    thin = np.linalg.qr(rng.normal(size=(500, 3, 3)))[0]  # flat cells: thickness 1 mm, extent 10 cm
    covs = np.concatenate([x @ x.transpose(0, 2, 1), thin @ np.diag([1e-6, 1e-2, 2e-2]) @ thin.transpose(0, 2, 1),
                           np.tile(np.diag([1.0, 1.0, 2.0]), (5, 1, 1)),  # two equal smallest: eigh's fallback
                           np.zeros((3, 3, 3))])
    evals, normal = eigen_batch(covs)
    w, v = np.linalg.eigh(covs)
    scale = np.maximum(np.abs(w).max(1, keepdims=True), 1e-300)
    assert (np.abs(evals - w) <= 1e-7 * scale).all()  # near-double roots lose half the digits, as expected
    assert np.allclose(np.linalg.norm(normal, axis=1), 1.0)
    # an eigenvector of the smallest eigenvalue (the sign, and within a double eigenvalue the direction, are free)
    resid = np.einsum("nij,nj->ni", covs, normal) - evals[:, :1] * normal
    assert (np.abs(resid) <= 1e-7 * scale).all()
    assert np.allclose(np.abs((normal[:1000] * v[:1000, :, 0]).sum(1)), 1.0)


def test_block_means_of_2x2_pixels():
    a = np.arange(35, dtype=np.float32).reshape(5, 7)
    expect = a[:4, :6].reshape(2, 2, 3, 2).mean((1, 3))
    assert np.allclose(block_mean_2x2(a), expect)



@pytest.mark.parametrize("zero_share", [0.0, 0.3, 0.8, 1.0])
def test_group_by_label_is_a_stable_sort(zero_share):
    # the labeller's pixel grouping, sorting only the non-background labels when most are 0: the order must
    # still be exactly a stable argsort (instances and their pixel order depend on it)
    rng = np.random.default_rng(7)
    for n_labels in (2, 50, 70000):
        labels = np.where(rng.random(5000) < zero_share, 0, rng.integers(1, n_labels, 5000))
        order, starts = group_by_label(labels, n_labels)
        assert np.array_equal(order, np.argsort(labels, kind="stable"))
        assert np.array_equal(np.diff(starts), np.bincount(labels, minlength=n_labels))


def test_dilate_grid_of_a_stack_is_each_grid_dilated():
    from planesegnet.labelling.cells import dilate_grid

    rng = np.random.default_rng(8)
    grids = rng.random((4, 6, 9)) < 0.1
    grids[0] = False
    grids[1, 0, 0] = grids[1, 5, 8] = True  # corners: the border is not wrapped around
    stacked = dilate_grid(grids)
    for g, d in zip(grids, stacked):
        p = np.pad(g, 1)
        expect = np.zeros_like(g)
        for dy in range(3):
            for dx in range(3):
                expect |= p[dy:dy + 6, dx:dx + 9]
        assert np.array_equal(dilate_grid(g), expect) and np.array_equal(d, expect)
    assert not stacked[0].any() and stacked[1, 1, 1] and stacked[1, 4, 7]
