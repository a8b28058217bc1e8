"""The numba kernels of the contour step against their NumPy references."""

from __future__ import annotations

import numpy as np
import pytest

from chainshape.contour import microscopy as m
from chainshape.contour.centerline import (
    TAPER_OUT,
    TAPER_W,
    _bead_mean_shift_python,
    _Crop,
    _normals,
    _ridge_moments,
    _stencil,
    _tangents,
    locate_beads,
    resolve_engine,
)
from labframe.errors import InputError

pytest.importorskip("numba", reason="the kernels need numba")


def _crop(seed=0, shape=(9, 40, 50), is2d=False):
    rng = np.random.default_rng(seed)
    img = rng.normal(size=(1,) + shape[1:] if is2d else shape).astype(np.float32)
    return _Crop(img, img, img > 0, np.array([3.0, 7.0, 11.0]), np.array([0.5, 0.2, 0.2]), is2d)


@pytest.mark.parametrize("is2d", [False, True])
def test_ridge_moments_numba_equals_numpy(is2d):
    crop = _crop(1, is2d=is2d)
    rng = np.random.default_rng(2)
    # points inside and partly outside the crop (zero outside in both implementations)
    P = np.column_stack(
        [
            rng.uniform(1.5, 13.5, 60),
            rng.uniform(0.8, 10.0, 60),
            np.full(60, 1.5) if is2d else rng.uniform(1.0, 6.5, 60),
        ]
    )
    T = _tangents(np.cumsum(rng.normal(size=(60, 3)), axis=0))
    n1, n2 = _normals(T, is2d)
    u, v, W = _stencil(1.48, is2d)
    a = _ridge_moments(crop, P, n1, n2, u, v, W, "python")
    b = _ridge_moments(crop, P, n1, n2, u, v, W, "numba")
    # float32 image, float64 sums: agreement to rounding
    np.testing.assert_allclose(b, a, rtol=1e-6, atol=1e-6)


def test_bead_mean_shift_numba_equals_numpy():
    from chainshape.contour._kernels import bead_mean_shift

    vox = np.array([0.5, 0.2, 0.2])
    ch = m.buckled_chain(8, wavelength_um=7, amplitude_um=0.8, center_um=(6.3, 5.1, 2.7))
    img = m.render_stack([ch], shape=(12, 56, 64), voxel_um=vox, seed=3).astype(np.float32) - 5
    d = 1.48
    pad = np.array([3, 7, 7])
    oz, oy, ox = np.mgrid[-3:4, -7:8, -7:8]
    off = np.stack([oz.ravel(), oy.ravel(), ox.ravel()], axis=1)
    imgp = np.pad(img, [(p, p) for p in pad])
    limits = np.array(img.shape, dtype=float) - 1
    # start 1-2 voxels away from the true centres (voxel coordinates z, y, x)
    rng = np.random.default_rng(4)
    c0 = ch.beads_um[:, ::-1] / vox + rng.uniform(-1.5, 1.5, size=(8, 3))
    ref = _bead_mean_shift_python(imgp, pad, off, vox, d, 0.3 * d, 0.45 * d, 10, limits, c0)
    got = c0.copy()
    bead_mean_shift(
        imgp,
        pad.astype(np.int64),
        off.astype(np.int64),
        vox,
        d,
        0.3 * d,
        0.45 * d,
        TAPER_OUT,
        TAPER_W,
        10,
        limits,
        got,
    )
    np.testing.assert_allclose(got, ref, atol=1e-9)
    # and both converge near the beads: from up to 1.5 voxels (0.75 um in z) away, 10
    # iterations, no maximum-based seeding as in locate_beads -> 0.1 um
    err = np.linalg.norm((got - ch.beads_um[:, ::-1] / vox) * vox, axis=1)
    assert err.max() < 0.1


def test_engines_give_the_same_beads_and_engine_names():
    ch = m.straight_chain(6, center_um=(5.0, 4.0, 2.5), angle_deg=25)
    vox = np.array([0.5, 0.2, 0.2])
    img = m.render_stack([ch], shape=(10, 40, 52), voxel_um=vox, seed=5).astype(np.float32) - 5
    crop = _Crop(img, img, img > 30, np.zeros(3), vox, False)
    a = locate_beads(crop, bead_diameter_um=1.48, engine="python")
    b = locate_beads(crop, bead_diameter_um=1.48, engine="numba")
    np.testing.assert_allclose(a, b, atol=1e-9)
    assert a.shape == (6, 3)
    assert resolve_engine("auto") == "numba"
    with pytest.raises(InputError, match="engine"):
        resolve_engine("gpu")


# --------------------------------------------------------------------------- segmentation kernels


def _smooth_field(seed, shape=(7, 45, 52)):
    """A smooth random float32 field with blobs above and below the thresholds used below."""
    from scipy import ndimage as ndi

    rng = np.random.default_rng(seed)
    f = ndi.gaussian_filter(rng.normal(size=shape), 1.5)
    return (f / f.std()).astype(np.float32)


def test_bilinear_field_equals_numpy():
    from chainshape.contour._kernels import bilinear_field
    from chainshape.contour.segment import _bilinear_python, _interp_weights

    rng = np.random.default_rng(5)
    med = rng.uniform(3, 9, size=(4, 5, 1)).astype(np.float32)  # one block column: constant in x
    iy, ty = _interp_weights(np.arange(37), 3 + 7.0 * np.arange(5))
    ix, tx = _interp_weights(np.arange(29), np.array([14.0]))
    out = np.empty((4, 37, 29), dtype=np.float32)
    bilinear_field(med, iy, ty, ix, tx, out)
    ref = _bilinear_python(med, iy, ty, ix, tx)
    # float32 field from float64 weights: the two differ by float32 rounding of the sums
    np.testing.assert_allclose(out, ref, rtol=2e-6)
    med = rng.uniform(3, 9, size=(3, 4, 6)).astype(np.float32)
    iy, ty = _interp_weights(np.arange(40), 4 + 9.5 * np.arange(4))
    ix, tx = _interp_weights(np.arange(51), 2 + 8.0 * np.arange(6))
    out = np.empty((3, 40, 51), dtype=np.float32)
    bilinear_field(med, iy, ty, ix, tx, out)
    np.testing.assert_allclose(out, _bilinear_python(med, iy, ty, ix, tx), rtol=2e-6)
    # an interpolation reproduces its nodes (the block centres) and stays within their range
    assert out.min() >= med.min() - 1e-5
    assert out.max() <= med.max() + 1e-5


@pytest.mark.parametrize("shape", [(3, 20, 30), (2, 17, 23)])
def test_bin_mean_equals_numpy(shape):
    from chainshape.contour._kernels import bin_mean
    from chainshape.contour.segment import _bin_python

    img = np.random.default_rng(6).normal(size=shape).astype(np.float32)
    out = np.empty((shape[0], shape[1] // 2, shape[2] // 2), dtype=np.float32)
    bin_mean(img, 2, out)
    # four float32 values summed in another order: a few ulp
    np.testing.assert_allclose(out, _bin_python(img, 2), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("sigma", [(0.355, 0.444, 0.444), (0.0, 1.3, 0.7), (2.1, 0.0, 0.0)])
def test_gaussian_equals_scipy(sigma):
    from chainshape.contour.segment import _gaussian_python, _smooth

    img = np.random.default_rng(7).normal(size=(6, 21, 33)).astype(np.float32)
    got = _smooth(img, sigma, "numba")
    # same weights, same float64 sums in the same order, float32 between passes
    np.testing.assert_allclose(got, _gaussian_python(img, sigma), rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("mode", ["nearest", "constant"])
@pytest.mark.parametrize("parallel", [False, True])
def test_crop_gaussian_equals_scipy(mode, parallel):
    from scipy import ndimage as ndi

    from chainshape.contour.centerline import gaussian

    img = np.random.default_rng(14).normal(size=(5, 19, 26)).astype(np.float32) + 2.0
    for sigma, truncate in (((0.5, 0.5, 0.5), 4.0), ((0.6, 1.48, 1.48), 3.0), ((0, 2, 0.9), 3)):
        got = gaussian(img, sigma, mode=mode, truncate=truncate, engine="numba", parallel=parallel)
        ref = ndi.gaussian_filter(img, sigma, mode=mode, truncate=truncate)
        # float32 between passes in both; float64 sums in the same order
        np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-6)
        assert got.dtype == np.float32


@pytest.mark.parametrize("seed", [8, 9])
def test_hysteresis_labels_equal_scipy(seed):
    from chainshape.contour.segment import _hysteresis_python, hysteresis_labels

    f = _smooth_field(seed)
    lab_n, objs_n = hysteresis_labels(f, 0.5, 1.5, engine="numba")
    lab_p, objs_p = _hysteresis_python(f, 0.5, 1.5)
    assert lab_p.max() >= 3  # several regions, some dropped (below high) in between
    np.testing.assert_array_equal(lab_n, lab_p)
    assert objs_n == objs_p
    # a region with no voxel above high is gone: every kept label reaches it
    for i in range(1, lab_n.max() + 1):
        assert f[lab_n == i].max() > 1.5


def test_upsample_labels_equal_numpy():
    from chainshape.contour.segment import _labels_window, _upsample_boxes, _upsample_labels

    lab = np.random.default_rng(10).integers(0, 4, size=(3, 8, 11)).astype(np.int32)
    up_n = _upsample_labels(lab, 2, (17, 23), "numba")
    up_p = _upsample_labels(lab, 2, (17, 23), "python")
    np.testing.assert_array_equal(up_n, up_p)
    assert _upsample_boxes([(slice(0, 3), slice(0, 8), slice(0, 11))], 2, (8, 11), (17, 23)) == [
        (slice(0, 3), slice(0, 17), slice(0, 23))
    ]
    # a window of the full-grid labels made from the binned grid alone, edges included
    for bb in [(slice(1, 3), slice(3, 17), slice(0, 9)), (slice(0, 3), slice(0, 17), slice(5, 23))]:
        np.testing.assert_array_equal(_labels_window(lab, 2, bb, (17, 23)), up_p[bb])


def test_segment_engines_agree():
    from chainshape.contour.segment import segment

    ch = m.buckled_chain(9, wavelength_um=8, amplitude_um=0.7, center_um=(12.8, 12.8, 5.0))
    st = m.render_stack([ch], shape=(20, 128, 128), voxel_um=(0.5, 0.2, 0.2), seed=12)
    a = segment(st, voxel_um=(0.5, 0.2, 0.2), bead_diameter_um=1.48, engine="python")
    b = segment(st, voxel_um=(0.5, 0.2, 0.2), bead_diameter_um=1.48, engine="numba")
    np.testing.assert_array_equal(a.labels, b.labels)
    assert a.labels.shape == st.shape
    assert b.grid_bin == 2
    bb = b.candidates[0].bbox
    np.testing.assert_array_equal(b.labels_in(bb), a.labels[bb])
    # background field and smoothing to float32 rounding of values of ~100 photons
    np.testing.assert_allclose(b.residual, a.residual, atol=1e-4)
    np.testing.assert_allclose(b.smoothed, a.smoothed, atol=1e-4)
    assert [c.bbox for c in a.candidates] == [c.bbox for c in b.candidates]
    assert len(a.candidates) == 1


# --------------------------------------------------------------------------- geodesic path


def test_geodesic_equals_scipy_dijkstra():
    from scipy import ndimage as ndi

    from chainshape.contour._kernels import geodesic
    from chainshape.contour.centerline import _geodesic_python

    mask = _smooth_field(11, shape=(6, 30, 40)) > 0.3
    lab, _ = ndi.label(mask, structure=np.ones((3, 3, 3)))
    mask = lab == np.argmax(np.bincount(lab.ravel())[1:]) + 1  # the largest region
    v = np.array([0.5, 0.2, 0.2])
    dt = ndi.distance_transform_edt(np.pad(mask, 1), sampling=v)[1:-1, 1:-1, 1:-1]
    flat = np.flatnonzero(mask)
    start = int(np.argmax(dt.ravel()[flat]))
    ref, _ = _geodesic_python(mask, dt, v, start)
    dist, pred = np.empty(mask.size), np.empty(mask.size, dtype=np.int64)
    geodesic(mask, dt, v, int(flat[start]), dist, pred)
    assert np.isfinite(ref).all()
    assert flat.size > 200
    # shortest-path costs are unique (the paths need not be): same sums to rounding
    np.testing.assert_allclose(dist[flat], ref, rtol=1e-12)
    assert np.isinf(np.delete(dist, flat)).all()
    # each predecessor is a 26-neighbour on a shortest path: cost(pred) + step cost = cost
    far = flat[np.argmax(dist[flat])]
    g = far
    while pred[g] >= 0:
        p = pred[g]
        a, b = np.unravel_index(p, mask.shape), np.unravel_index(g, mask.shape)
        off = np.subtract(b, a)
        assert np.abs(off).max() == 1
        w = np.sqrt(((off * v) ** 2).sum()) / ((0.5 * (dt[a] + dt[b])) ** 2 + 1e-3)
        assert dist[p] + w == pytest.approx(dist[g], rel=1e-12)
        g = p
    assert g == flat[start]


def test_initial_path_engines_agree():
    from chainshape.contour.centerline import _initial_path

    ch = m.buckled_chain(12, wavelength_um=9, amplitude_um=1.0, center_um=(12.8, 12.8, 5.0))
    vox = np.array([0.5, 0.2, 0.2])
    img = m.render_stack([ch], shape=(20, 128, 128), voxel_um=vox, seed=13).astype(np.float32)
    crop = _Crop(img - 5, img - 5, img > 40, np.zeros(3), vox, False)
    a = _initial_path(crop, "python")
    b = _initial_path(crop, "numba")
    assert a.shape[0] > 50
    # the far ends and the path length agree (ties between equal-cost paths may differ)
    np.testing.assert_allclose(b[[0, -1]], a[[0, -1]], atol=1e-9)
    la = np.linalg.norm(np.diff(a, axis=0), axis=1).sum()
    lb = np.linalg.norm(np.diff(b, axis=0), axis=1).sum()
    assert lb == pytest.approx(la, rel=0.02)


@pytest.mark.parametrize(("n_pts", "knot_um"), [(60, 1.48), (9, 1.48), (200, 0.3)])
def test_lsq_curve_numba_equals_scipy(n_pts, knot_um):
    from chainshape.contour.centerline import _lsq_curve

    rng = np.random.default_rng(n_pts)
    s = np.linspace(0, 12.0, n_pts)
    pts = np.column_stack([s, 0.8 * np.sin(s / 2), 0.2 * np.cos(s)]) + rng.normal(
        scale=0.05, size=(n_pts, 3)
    )
    a = _lsq_curve(pts, knot_um, "python")
    b = _lsq_curve(pts, knot_um, "numba")
    # the same least-squares problem (normal equations here, SciPy's own solver there): the
    # curves agree to rounding of a well-conditioned fit
    np.testing.assert_allclose(b, a, atol=1e-9)
    assert a.shape[0] > 1000  # 0.01 um sampling of a > 12 um curve


def test_lsq_curve_numba_falls_back_without_data_between_knots():
    from chainshape.contour.centerline import _lsq_curve

    # two clusters of points with a wide gap: interior knots in the gap have no data
    s = np.concatenate([np.linspace(0, 1, 8), np.linspace(9, 10, 8)])
    pts = np.column_stack([s, np.zeros_like(s), np.zeros_like(s)])
    np.testing.assert_allclose(_lsq_curve(pts, 1.0, "numba"), _lsq_curve(pts, 1.0, "python"))


# --------------------------------------------------------------------------- per-object kernels


def _object_crop(seed=21, n_beads=10, amplitude_um=0.8):
    """A segmented buckled chain and its crop, as extract_chains makes them."""
    from chainshape.contour.extract import _crop
    from chainshape.contour.segment import segment

    vox = (0.5, 0.2, 0.2)
    ch = m.buckled_chain(
        n_beads, wavelength_um=8, amplitude_um=amplitude_um, center_um=(12.8, 12.8, 5.0)
    )
    st = m.render_stack([ch], shape=(20, 128, 128), voxel_um=vox, seed=seed)
    seg = segment(st, voxel_um=vox, bead_diameter_um=1.48, engine="numba")
    assert len(seg.candidates) == 1
    return _crop(seg, seg.candidates[0], vox, 1.48, False, "numba"), ch


def test_refine_ridge_equals_the_reference_loop():
    from chainshape.contour.centerline import _initial_path, _lsq_curve, _refine_points

    crop, ch = _object_crop()
    path = _initial_path(crop, "numba")
    core = _lsq_curve(path, 1.48, "numba")[100:-100]  # a smoothed path, ends dropped
    pa, da = _refine_points(crop, core, 1.48, 4, 1.48, "python")
    pb, db = _refine_points(crop, core, 1.48, 4, 1.48, "numba")
    assert pa.shape == pb.shape
    assert da.shape == db.shape
    # the same steps: float32 samples summed in another order (relative 1e-7 of centroid
    # shifts < 0.6 um) and the spline's normal equations instead of SciPy's QR (1e-9 um);
    # four iterations keep the difference far below 1e-6 um
    np.testing.assert_allclose(pb, pa, atol=1e-6)
    np.testing.assert_allclose(db, da, atol=1e-6)
    # and the refinement did something: the spline through the points lies on the true
    # centre line within the route's accuracy (0.05 um), the voxel path only within ~a voxel
    from scipy.spatial import cKDTree

    tree = cKDTree(ch.curve_um)
    assert np.sqrt(np.mean(tree.query(db)[0] ** 2)) < 0.05
    assert np.sqrt(np.mean(tree.query(core)[0] ** 2)) > 0.05


def test_refine_ridge_short_curves_and_declined_fits():
    from chainshape.contour._kernels import _lsq_dense
    from chainshape.contour.centerline import _refine_points

    crop, ch = _object_crop()
    # a curve of 0.5 um: 3 points, no spline (both keep the points as the curve)
    c = ch.curve_um[len(ch.curve_um) // 2]
    poly = np.array([c, c + [0.25, 0.0, 0.0], c + [0.5, 0.0, 0.0]])
    pa, da = _refine_points(crop, poly, 1.48, 2, 1.48, "python")
    pb, db = _refine_points(crop, poly, 1.48, 2, 1.48, "numba")
    assert pb.shape == (3, 3)
    np.testing.assert_allclose(pb, pa, atol=1e-6)
    np.testing.assert_allclose(db, da, atol=1e-6)
    # three distinct points (the fourth repeats one): the kernel declines the cubic fit, as
    # _lsq_curve hands such input to SciPy
    pts = np.array([[10.0, 12.8, 5.0], [10.1, 12.8, 5.0], [10.1, 12.8, 5.0], [10.2, 12.8, 5.0]])
    ok, _ = _lsq_dense(pts, 1.48, 0.01)
    assert not ok
    ok, dense = _lsq_dense(pts + np.arange(4)[:, None] * [0.0, 0.01, 0.0], 1.48, 0.01)
    assert ok
    assert dense.shape[0] > 10


def test_find_tip_and_half_width_kernels_equal_numpy():
    from chainshape.contour.centerline import (
        _end_extension,
        _find_tip,
        _initial_path,
        _lateral_half_width,
        _lsq_curve,
        _refine_points,
    )
    from chainshape.curves import arclength

    crop, ch = _object_crop(seed=22)
    core = _lsq_curve(_initial_path(crop, "numba"), 1.48, "numba")[100:-100]
    dense = _refine_points(crop, core, 1.48, 4, 1.48, "numba")[1]  # a centred curve
    ext = _end_extension(dense, 1.48, 2.96)
    se = arclength(ext)
    for s_end, out in ((2.96, -1), (se[-1] - 2.96, 1), (3.5, -1), (se[-1] - 2.5, 1)):
        a = _find_tip(crop, ext, s_end, out, 1.48, "python")
        b = _find_tip(crop, ext, s_end, out, 1.48, "numba", se)
        # interpolated float32 samples, equal but for the order of the 8 products; a
        # crossing moves with them by far less than 1e-6 um
        assert b == pytest.approx(a, abs=1e-6)
    # the half-maximum tips lie inside the true tips by the PSF's offset, which
    # ridge_centerline corrects by at most d/4 per end: tip to tip is L - d/2 .. L
    length = _find_tip(crop, ext, se[-1] - 2.96, 1, 1.48, "numba", se) - _find_tip(
        crop, ext, 2.96, -1, 1.48, "numba", se
    )
    assert ch.length_um - 0.74 < length < ch.length_um + 0.05
    wa = _lateral_half_width(crop, dense, 1.48, "python")
    wb = _lateral_half_width(crop, dense, 1.48, "numba")
    assert wb == pytest.approx(wa, abs=1e-6)
    assert 0.3 < wa < 1.0  # about d/2 = 0.74 um, less the PSF's offset at half maximum


@pytest.mark.parametrize("is2d", [False, True])
def test_far_fraction_equals_kdtree(is2d):
    from chainshape.contour.centerline import Centerline
    from chainshape.contour.extract import _branched

    rng = np.random.default_rng(7)
    shape = (1, 40, 60) if is2d else (8, 40, 60)
    mask = rng.random(shape) < 0.3
    vox = np.array([0.5, 0.2, 0.2])
    crop = _Crop(
        mask.astype(np.float32), mask.astype(np.float32), mask, np.array([2, 5, 7]), vox, is2d
    )
    # a curved line through the box: part of the voxels near it, part far
    t = np.linspace(0, 1, 30)
    pts = np.column_stack([1.6 + 10 * t, 2 + 3 * t**2, np.full_like(t, 2.5)])
    cl = Centerline(pts, t, pts[[0, -1]], 10.0, None, 7, False, "ridge", 0.0)
    for d in (0.5, 1.48, 3.0):
        a = _branched(crop, cl, d, "python")
        b = _branched(crop, cl, d, "numba")
        # the same distances to the same vertices: equal but where a voxel lies at 1.2 d
        # to rounding (probability ~0)
        assert b == a
    assert 0.05 < _branched(crop, cl, 1.48, "numba") < 0.95


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_masked_maxima_equal_peak_local_max(seed):
    from skimage.feature import peak_local_max

    from chainshape.contour.centerline import _masked_maxima

    G = _smooth_field(seed, shape=(9, 40, 44))
    mask = _smooth_field(seed + 10, shape=(9, 40, 44)) > -0.2
    fp = np.ones((3, 5, 5), dtype=bool)
    fp[0, 0, 0] = fp[-1, -1, -1] = False
    for thr in (-1.0, 0.3):
        ref = peak_local_max(
            G,
            footprint=fp,
            labels=mask.astype(np.int32),
            threshold_abs=thr,
            exclude_border=False,
        )
        got = _masked_maxima(G, mask, fp, thr)
        assert ref.shape[0] > 3
        np.testing.assert_array_equal(got, ref[np.lexsort(ref.T[::-1])])
    # a flat object: the voxels an opening removes (scikit-image's rule for a trivial image)
    flat = np.zeros((5, 12, 12), dtype=np.float32)
    obj = np.zeros(flat.shape, dtype=bool)
    obj[1:4, 2:9, 2:9] = True
    obj[2, 5, 9:11] = True  # a thin spur
    flat[obj] = 1.0
    ref = peak_local_max(
        flat, footprint=fp, labels=obj.astype(np.int32), threshold_abs=0.5, exclude_border=False
    )
    np.testing.assert_array_equal(_masked_maxima(flat, obj, fp, 0.5), ref[np.lexsort(ref.T[::-1])])


def test_segmentation_distance_is_the_initial_paths_own():
    import dataclasses

    from chainshape.contour.centerline import _initial_path

    crop, _ = _object_crop(seed=23)
    assert crop.distance_um is not None
    bare = dataclasses.replace(crop, distance_um=None, distance_origin_vox=None)
    # the transform of the same mask with the same sampling: the same path, exactly
    np.testing.assert_array_equal(_initial_path(crop, "numba"), _initial_path(bare, "numba"))
    # a stored transform that does not fit the mask's box is not used
    odd = dataclasses.replace(crop, distance_um=crop.distance_um[:-1])
    np.testing.assert_array_equal(_initial_path(odd, "numba"), _initial_path(bare, "numba"))


# --------------------------------------------------------------------------- measures (meas)


def _dense_lines():
    """Centre lines of every shape class, resampled every 0.1 um (linspace arc length, as the
    extractor's), and one sampled unevenly (exact sines in the undulation kernel)."""
    from chainshape.contour.centerline import _resample

    d = 1.48
    truths = [
        m.straight_chain(10, center_um=(12.9, 12.7, 4.8)),
        m.straight_chain(8, center_um=(12.9, 12.7, 4.8), angle_deg=17, elevation_deg=20),
        m.rotated_chain(9, psi_deg=25, center_um=(12.7, 12.9, 5.1)),
        m.buckled_chain(12, wavelength_um=9, amplitude_um=1.0, center_um=(12.8, 12.8, 5.0)),
        m.buckled_chain(14, wavelength_um=6, amplitude_um=0.6, center_um=(12.8, 12.8, 5.0)),
        m.s_shaped_chain(11, slope=0.1, cubic_per_um2=1 / 50, center_um=(12.8, 12.8, 5.0)),
        m.hairpin_chain(14, bend_radius_um=0.5 * d, center_um=(12.8, 12.8, 5.0)),
        m.hairpin_chain(14, bend_radius_um=2.0 * d, center_um=(12.8, 12.8, 5.0), angle_deg=40),
    ]
    lines = []
    for t in truths:
        P, s = _resample(t.curve_um, 0.1)
        lines.append((P, s))
    rng = np.random.default_rng(7)
    P = truths[2].curve_um[::37] + rng.normal(scale=0.01, size=(truths[2].curve_um[::37].shape))
    lines.append(
        (P, np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))]))
    )
    return lines


def _bead_sequences():
    """Bead centres (about d apart), one with a gap (broken), as the simulator's chains."""
    rng = np.random.default_rng(3)
    seqs = []
    for n, gap in [(12, 0.0), (20, 0.0), (9, 0.5)]:
        ang = np.cumsum(rng.normal(scale=0.25, size=n - 1))
        steps = 1.48 * np.column_stack([np.cos(ang), np.sin(ang)])
        steps[n // 2] *= 1 + gap
        seqs.append(np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)]))
    return seqs


def test_shape_measures_equal_classify_shape():
    import math

    from chainshape.contour._kernels import shape_measures
    from chainshape.shapes import (
        DEFLECTION_TOL_D,
        FOLD_ALONG_D,
        FOLD_STEP_D,
        GAP_TOL_D,
        classify_shape,
    )

    d = 1.48
    chains = [P[:, :2] for P, _ in _dense_lines()] + _bead_sequences()
    classes = set()
    for i, xy in enumerate(chains):
        for field in (90.0, 90.0 + 37.0 * i):
            ref = classify_shape(xy[:, 0], xy[:, 1], bead_diameter_um=d, field_angle_deg=field)
            phi = math.radians(field - 90.0)
            o = np.empty(9)
            tol = DEFLECTION_TOL_D * d
            args = (math.cos(phi), math.sin(phi), d, tol, GAP_TOL_D, FOLD_ALONG_D, FOLD_STEP_D, o)
            assert shape_measures(xy[:, 0].copy(), xy[:, 1].copy(), *args)
            # the same pairs and the same squares: the closest approach to the bit; counts exact
            assert o[8] == ref.fold_contact_d
            assert (int(o[2]), int(o[6])) == (ref.n_lobes, ref.n_pieces)
            # the rest to rounding (the deflection is a difference of ~L-sized coordinates, the
            # length a pairwise sum in NumPy)
            scale = max(ref.length_um, 1.0)
            np.testing.assert_allclose(o[1], ref.max_deflection_um, rtol=0, atol=1e-13 * scale)
            want = [ref.psi_deg, ref.turning_deg, ref.end_to_end_um, ref.length_um, ref.max_gap_um]
            np.testing.assert_allclose(o[[0, 3, 4, 5, 7]], want, rtol=1e-12, atol=1e-12)
            classes.add(ref.shape_class)
    assert classes >= {"straight", "rotated", "buckled", "s-shape", "hairpin", "broken"}
    # bad input: refused (the reference raises)
    assert not shape_measures(np.array([0.0, np.nan, 1.0]), np.zeros(3), *args)
    assert not shape_measures(np.zeros(1), np.zeros(1), *args)


def test_measure_engines_agree():
    from chainshape.contour.measure import _measure, chain_frame, measure_chain, orient_centerline

    d = 1.48
    n_und = 0
    for P, s in _dense_lines():
        for kw in (dict(field_direction=np.array([0.0, 1.0, 0.0])), {}):
            fr = chain_frame(P, s, **kw)
            P2, s2, _ = orient_centerline(P, s, fr)
            ra, pa = measure_chain(P2, s2, fr, bead_diameter_um=d)
            rb, pb = _measure(
                P2,
                s2,
                fr,
                bead_diameter_um=d,
                straight_tolerance_um=None,
                psi_tolerance_deg=None,
                engine="numba",
            )
            assert ra.keys() == rb.keys()
            for k, va in ra.items():
                if isinstance(va, (str, tuple, int)):
                    assert rb[k] == va, k
                elif k == "max_deflection_um":
                    # a difference of ~L-sized coordinates: rounding ~ eps L
                    assert rb[k] == pytest.approx(va, rel=0, abs=1e-13 * s[-1]), k
                else:
                    # wavelength and amplitude: Brent's steps from residuals equal to ~1e-15
                    # (sines rotated over 4 points, normal equations for SciPy's lstsq) land
                    # within ~1e-13 of the reference's
                    assert rb[k] == pytest.approx(va, rel=1e-11, nan_ok=True), k
            n_und += np.isfinite(ra["wavelength_um"])
            np.testing.assert_array_equal(pb["frame_um"], pa["frame_um"])
            np.testing.assert_allclose(pb["curvature_per_um"], pa["curvature_per_um"], rtol=1e-12)
            np.testing.assert_allclose(
                pb["deflection_um"], pa["deflection_um"], rtol=0, atol=1e-13 * s[-1]
            )
    assert n_und >= 4  # the undulation fit ran


def _grid_residuals_numpy(s, u, grid):
    """The reference's residuals on the grid (all fits at once, as in ``undulation``)."""
    L = s[-1]
    sc = (s - 0.5 * L) / L
    k = 2 * np.pi / grid[:, None]
    A = np.stack(
        [
            np.sin(k * s),
            np.cos(k * s),
            np.ones((grid.size, s.size)),
            np.broadcast_to(sc, k.shape * 0 + (grid.size, s.size)),
        ],
        axis=1,
    )
    AtA = A @ A.transpose(0, 2, 1)
    coef = np.linalg.solve(AtA + 1e-12 * np.eye(4), (A @ u)[..., None])
    return np.sum((u[None] - (coef.transpose(0, 2, 1) @ A)[:, 0]) ** 2, axis=1)


@pytest.mark.parametrize("uniform", [True, False])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_undulation_fit_equals_reference(uniform, seed):
    from chainshape.contour._kernels import undulation_fit
    from chainshape.contour.measure import _geomspace, _undulation_numba, undulation

    rng = np.random.default_rng(seed)
    d = 1.48
    L = rng.uniform(6.0, 25.0)
    n = int(L / 0.1) + 1
    s = np.linspace(0.0, L, n) if uniform else np.sort(rng.uniform(0, L, n)) - 0.0
    if not uniform:
        s[0], s[-1] = 0.0, L
    lam = rng.uniform(2.5 * d, L)
    u = (
        rng.uniform(0.2, 1.0) * np.sin(2 * np.pi * s / lam + rng.uniform(0, 6))
        + 0.05 * s / L
        + rng.normal(scale=0.05, size=n)
    )
    grid = _geomspace(2 * d, 2 * L, 120)
    np.testing.assert_array_equal(grid, np.geomspace(2 * d, 2 * L, 120))
    out, res = np.empty(2), np.empty(120)
    assert undulation_fit(s, u, grid, 1e-4 * L, out, res)
    ref = _grid_residuals_numpy(s, u, grid)
    # the closed-form residual u.u - coef.A^T u rounds to ~n eps u.u; the rotated sines ~n eps
    np.testing.assert_allclose(res, ref, rtol=0, atol=1e-10 * (u @ u))
    assert np.argmin(res) == np.argmin(ref)
    want = undulation(s, u, bead_diameter_um=d)
    # Brent's steps on residuals that agree to ~1e-15: the minimiser to ~1e-13 (module notes)
    np.testing.assert_allclose(out, want, rtol=1e-11)
    np.testing.assert_allclose(_undulation_numba(s, u, bead_diameter_um=d), want, rtol=1e-11)
    assert abs(want[0] - lam) < 0.1 * lam  # the fit finds the wave (the test means something)
