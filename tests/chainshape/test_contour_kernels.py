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
    # the kernel reads the unpadded crop (zero beyond it), tabulates the Gaussian's factors
    # (exp(a) exp(b) for exp(a + b), powers of one exponential: the same weights to a few ulp)
    # and sums in another order: the same centres to ~1e-13 voxels after 10 contracting
    # iterations; 1e-9 leaves a wide margin
    bead_mean_shift(
        np.ascontiguousarray(img),
        pad.astype(np.int64),
        vox,
        d,
        0.3 * d,
        0.45 * d,
        TAPER_OUT,
        TAPER_W,
        10,
        got,
    )
    np.testing.assert_allclose(got, ref, atol=1e-9)
    # and both converge near the beads: from up to 1.5 voxels (0.75 um in z) away, 10
    # iterations, no maximum-based seeding as in locate_beads -> 0.1 um
    err = np.linalg.norm((got - ch.beads_um[:, ::-1] / vox) * vox, axis=1)
    assert err.max() < 0.1


@pytest.mark.parametrize("order", ["C", "F"])
def test_engines_give_the_same_beads_and_engine_names(order):
    ch = m.straight_chain(6, center_um=(5.0, 4.0, 2.5), angle_deg=25)
    vox = np.array([0.5, 0.2, 0.2])
    img = m.render_stack([ch], shape=(10, 40, 52), voxel_um=vox, seed=5).astype(np.float32) - 5
    # a Fortran-ordered mask as the segmentation's label windows give it
    crop = _Crop(img, img, np.asarray(img > 30, order=order), np.zeros(3), vox, False)
    a = locate_beads(crop, bead_diameter_um=1.48, engine="python")
    b = locate_beads(crop, bead_diameter_um=1.48, engine="numba")
    # the same maxima (the smoothing's sums identical), the mean shift's weights to rounding
    # (see test_bead_mean_shift_numba_equals_numpy)
    np.testing.assert_allclose(a, b, atol=1e-9)
    assert a.shape == (6, 3)
    # a 2D image (no z smoothing, no z window) and a float64 one (SciPy's smoothing then)
    ch2 = m.straight_chain(6, center_um=(5.0, 4.0, 0.0), angle_deg=25)
    img2 = m.render_stack([ch2], shape=(1, 40, 52), voxel_um=vox, seed=5).astype(np.float32) - 5
    for im in (img2, img2.astype(np.float64)):
        crop2 = _Crop(im, im, im > 30, np.zeros(3), vox, True)
        a2 = locate_beads(crop2, bead_diameter_um=1.48, engine="python")
        b2 = locate_beads(crop2, bead_diameter_um=1.48, engine="numba")
        np.testing.assert_allclose(a2, b2, atol=1e-9)
        assert a2.shape == (6, 3)
    assert resolve_engine("auto") == "numba"
    with pytest.raises(InputError, match="engine"):
        resolve_engine("gpu")


def test_engines_give_the_same_beads_for_a_flat_and_an_empty_object():
    from chainshape.contour._kernels import masked_maxima
    from chainshape.contour.centerline import _bead_geometry

    vox = np.array([0.5, 0.2, 0.2])
    # a flat object (every voxel the same after the smoothing: the interior of a uniform
    # slab): the maxima kernel says so and locate_beads applies the reference's rule
    img = np.zeros((12, 40, 40), dtype=np.float32)
    img[1:11, 2:38, 2:38] = 100.0
    mask = np.zeros(img.shape, dtype=bool)
    mask[5:7, 18:22, 18:22] = True
    crop = _Crop(img, img, mask, np.array([2.0, 3.0, 4.0]), vox, False)
    geo = _bead_geometry(1.48, tuple(vox), False)
    bbox = np.array([5, 7, 18, 22, 18, 22])
    all_max, _, _ = masked_maxima(img, mask, np.zeros(3, dtype=np.int64), bbox, geo["fp_off"])
    assert all_max
    a = locate_beads(crop, bead_diameter_um=1.48, engine="python")
    b = locate_beads(crop, bead_diameter_um=1.48, engine="numba")
    assert a.shape[0] >= 1
    # the same seeds (the reference's rule in both), the mean shift to rounding
    np.testing.assert_allclose(b, a, atol=1e-9)
    empty = _Crop(img, img, np.zeros(img.shape, dtype=bool), np.zeros(3), vox, False)
    for engine in ("python", "numba"):
        assert locate_beads(empty, bead_diameter_um=1.48, engine=engine).shape == (0, 3)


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


def _median_samples(rng):
    """Seeded samples for the selection kernels: continuous, many ties (Poisson counts), sorted,
    signed zeros (NumPy's median of -0.0 is +0.0), odd and even sizes, below and above the
    bracketed selection's 32 768."""
    for n in (1, 2, 3, 4, 225, 1000, 40_000, 40_001, 302_474):
        yield rng.normal(size=n)
        yield rng.poisson(5, size=n).astype(np.float64)
        yield np.sort(rng.normal(size=n))[::-1].copy()
        yield np.where(rng.random(n) < 0.5, -0.0, 0.0) + (rng.random(n) < 0.1)
        yield np.repeat(rng.normal(size=n // 50 + 1), 50)[:n].copy()
    # a period equal to the bracket's sampling stride: the bracket misses, all are selected
    x = rng.normal(size=40_960)
    x[::10] += 1e6
    yield x


def test_median_kernels_equal_numpy():
    from chainshape.contour._kernels import _median_inplace, median_abs_deviation
    from chainshape.contour.segment import _robust_sigma, robust_sigma

    rng = np.random.default_rng(41)
    for x in _median_samples(rng):
        # selection returns an element (or the mean of two) exactly as NumPy: bitwise equal
        ref = np.median(x)
        assert np.float64(_median_inplace(x.copy(), x.size)).tobytes() == ref.tobytes()
        mad = np.median(np.abs(x - ref))
        assert np.float64(median_abs_deviation(x.copy())).tobytes() == mad.tobytes()
        x32 = x.astype(np.float32)
        assert np.float32(_median_inplace(x32.copy(), x.size)).tobytes() == np.median(x32).tobytes()
    # robust_sigma's strided sample of a large array, by the kernel and by NumPy
    big = rng.normal(3.0, 2.0, size=(7, 301, 311)).astype(np.float32)
    assert _robust_sigma(big, "numba") == robust_sigma(big)
    assert abs(robust_sigma(big) / 2.0 - 1) < 0.01  # 300 000 values: 0.2 % standard error


def test_block_medians_equal_numpy():
    from chainshape.contour.segment import _block_medians, _block_medians_numba

    rng = np.random.default_rng(42)
    for trial in range(12):
        nz, ny, nx = 2, int(rng.integers(20, 70)), int(rng.integers(20, 70))
        by, bx = int(rng.integers(4, 16)), int(rng.integers(4, 16))
        grid = (ny // by, nx // bx)
        lo = ((ny - grid[0] * by) // 2, (nx - grid[1] * bx) // 2)
        for dt in (np.uint8, np.uint16, np.float32):
            if dt is np.float32:
                img = rng.normal(size=(nz, ny, nx)).astype(dt)
            elif trial % 2:  # a range wider than the counts' histogram: selection
                img = rng.integers(0, np.iinfo(dt).max, size=(nz, ny, nx), endpoint=True)
            else:  # photon counts: medians by counting
                img = rng.poisson(7, size=(nz, ny, nx))
            img = img.astype(dt)
            ref = _block_medians(img.astype(np.float32), *lo, grid, (by, bx))
            got = _block_medians_numba(img, *lo, grid, (by, bx), 2)
            # the same element (or mean of two) of the same float32 values: bitwise equal
            np.testing.assert_array_equal(got.view(np.uint32), ref.view(np.uint32))
    # one block per slice, every pixel
    img = rng.poisson(30, size=(3, 17, 24)).astype(np.uint16)
    got = _block_medians_numba(img, 0, 0, (1, 1), (17, 24), 1)[:, 0, 0]
    np.testing.assert_array_equal(got, np.median(img.reshape(3, -1), axis=1))


@pytest.mark.parametrize("shape", [(3, 20, 30), (2, 17, 23), (1, 33, 41)])
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
def test_residual_binned_equals_numpy(shape, dtype):
    from chainshape.contour._kernels import residual_binned
    from chainshape.contour.segment import _bin_python, _interp_weights

    rng = np.random.default_rng(43)
    nz, ny, nx = shape
    if dtype is np.float32:
        img = rng.normal(50, 10, size=shape).astype(dtype)
        sat = -1
    else:
        img = rng.poisson(30, size=shape).astype(dtype)
        sat = int(np.iinfo(dtype).max)
        img.flat[rng.choice(img.size, 17, replace=False)] = sat
    med = rng.uniform(20, 40, size=(nz, 3, 4)).astype(np.float32)
    iy, ty = _interp_weights(np.arange(ny), np.array([3.0, 9.5, 15.0]))
    ix, tx = _interp_weights(np.arange(nx), np.array([2.0, 8.0, 14.5, 20.0]))
    # the NumPy reference in the kernel's arithmetic (float64 weights, one float32 rounding of
    # the field, float32 difference; bins summed in float32 row by row): bitwise equal
    rows = (1.0 - ty)[None, :, None] * med[:, iy] + ty[None, :, None] * med[
        :, np.minimum(iy + 1, 2)
    ]
    bg = ((1.0 - tx) * rows[:, :, ix] + tx * rows[:, :, np.minimum(ix + 1, 3)]).astype(np.float32)
    ref = img.astype(np.float32) - bg
    r = ref[:, : ny // 2 * 2, : nx // 2 * 2]
    acc = np.float32(0) + r[:, 0::2, 0::2] + r[:, 0::2, 1::2] + r[:, 1::2, 0::2] + r[:, 1::2, 1::2]
    ref_bin = acc * np.float32(0.25)
    res = np.empty(shape, dtype=np.float32)
    binned = np.empty((nz, ny // 2, nx // 2), dtype=np.float32)
    n_sat = np.empty((nz, (ny + 1) // 2), dtype=np.int64)
    proj = np.empty((ny, nx), dtype=img.dtype)
    step = 7  # the robust sigma's strided sample, its positions not aligned with the rows
    sample = np.empty(-(-img.size // step))
    npairs = (ny + 1) // 2
    # in two ranges of row pairs (as in two threads): the same as one range (below)
    args = (img, med, iy, ty, ix, tx, sat, res, binned, n_sat, proj, sample, step)
    residual_binned(*args, 0, npairs // 2)
    residual_binned(*args, npairs // 2, npairs)
    np.testing.assert_array_equal(res.view(np.uint32), ref.view(np.uint32))
    # without the whole residual kept: the same binned copy and sample; any box of the
    # residual made afterwards by residual_box, to the bit
    binned2, sample2 = np.empty_like(binned), np.empty_like(sample)
    no_res = np.empty((0, 0, 0), dtype=np.float32)
    residual_binned(
        img, med, iy, ty, ix, tx, sat, no_res, binned2, n_sat, proj, sample2, step, 0, npairs
    )
    np.testing.assert_array_equal(binned2.view(np.uint32), binned.view(np.uint32))
    np.testing.assert_array_equal(sample2, sample)
    from chainshape.contour._kernels import residual_box

    for z0, z1, y0, y1, x0, x1 in [(0, nz, 0, ny, 0, nx), (nz - 1, nz, 3, ny, nx - 1, nx)]:
        box = np.empty((z1 - z0, y1 - y0, x1 - x0), dtype=np.float32)
        residual_box(img, med, iy, ty, ix, tx, z0, y0, x0, box)
        np.testing.assert_array_equal(box.view(np.uint32), res[z0:z1, y0:y1, x0:x1].view(np.uint32))
    np.testing.assert_array_equal(proj, img.max(axis=0))
    np.testing.assert_array_equal(sample, ref.ravel()[::step].astype(np.float64))
    np.testing.assert_array_equal(binned.view(np.uint32), ref_bin.view(np.uint32))
    # the binned mean against the plain mean (summed in another order): a few ulp
    np.testing.assert_allclose(binned, _bin_python(res, 2), rtol=1e-6, atol=1e-5)
    if sat >= 0:  # counted per slice and pair of rows
        pairs = np.pad(img == sat, [(0, 0), (0, ny % 2), (0, 0)]).reshape(nz, -1, 2, nx)
        np.testing.assert_array_equal(n_sat, pairs.sum(axis=(2, 3)))
    # no binning, one value per slice (zero weights)
    flat = med[:, :1, :1].copy()
    zeros = (np.zeros(ny, np.int64), np.zeros(ny), np.zeros(nx, np.int64), np.zeros(nx))
    res1 = np.empty(shape, dtype=np.float32)
    no_proj = np.empty((0, 0), dtype=img.dtype)
    no_bin, no_sample = np.empty((nz, 0, 0), np.float32), np.empty(0)
    residual_binned(img, flat, *zeros, sat, res1, no_bin, n_sat, no_proj, no_sample, 1, 0, npairs)
    np.testing.assert_array_equal(res1, img.astype(np.float32) - flat)


def test_segment_numba_passes_equal_python_reference():
    """The fused whole-stack passes give the reference's residual (to the bilinear field's
    float32 rounding), the same noise and the same input errors."""
    from chainshape.contour.segment import _residual_numba, _residual_python

    ch = m.straight_chain(8, center_um=(14.0, 12.0, 2.0), angle_deg=20)
    vox = (0.5, 0.2, 0.2)
    st = m.render_stack(
        [ch], shape=(8, 131, 150), voxel_um=vox, seed=44, background_gradient_per_um=2.0
    )
    for img in (
        st,
        st.astype(np.float32),
        st.astype(np.int32),
        np.minimum(st, 60).astype(np.uint8),
    ):
        sat = np.iinfo(img.dtype).max if img.dtype.kind in "iu" else None
        r_n, b_n, s_n, p_n = _residual_numba(img, vox, 1.48, 2, sat, True)
        r_p, b_p, s_p, p_p = _residual_python(img, vox, 1.48, 2, sat, True)
        np.testing.assert_array_equal(p_n, p_p)
        assert p_n.dtype == img.dtype
        # the einsum's field and the kernel's differ by float32 rounding of ~100 photons
        np.testing.assert_allclose(r_n, r_p, atol=1e-4)
        np.testing.assert_allclose(b_n, b_p, atol=1e-4)
        assert abs(s_n - s_p) <= 1e-4 * s_p
    bad = st.astype(np.float32)
    bad[3, 4, 5] = np.nan
    with pytest.raises(InputError, match="NaN"):
        _residual_numba(bad, vox, 1.48, 2, None)
    full = np.full((4, 64, 64), 255, dtype=np.uint8)
    with pytest.raises(InputError, match="saturated"):
        _residual_numba(full, vox, 1.48, 2, 255)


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
    # high thresholds: most rows hold no voxel above low and are skipped by the kernel
    lab_n, objs_n = hysteresis_labels(f, 2.2, 2.8, engine="numba")
    lab_p, objs_p = _hysteresis_python(f, 2.2, 2.8)
    assert lab_p.max() >= 3
    assert (f > 2.2).any(axis=2).mean() < 0.5
    np.testing.assert_array_equal(lab_n, lab_p)
    assert objs_n == objs_p
    empty_n, none_n = hysteresis_labels(f, 50.0, 60.0, engine="numba")  # nothing above low
    assert none_n == []
    assert not empty_n.any()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fill_slice_holes_equals_binary_fill_holes(seed):
    """The kernel's flood fill from each plane's border against ndi.binary_fill_holes per
    object (segment._fill_holes_python): rings (holes to close), a ring round another object
    (its voxels are not background: kept), a ring inside another's ring (label order
    decides), holes open to the box's edge, random speckle and boxes one voxel thin."""
    from chainshape.contour._kernels import fill_slice_holes
    from chainshape.contour.segment import _fill_holes_python

    rng = np.random.default_rng(seed)
    nz, ny, nx = 4, 40, 48
    lab = np.zeros((nz, ny, nx), dtype=np.int32)
    yy, xx = np.mgrid[0:ny, 0:nx]

    def ring(cy, cx, r0, r1):
        rr = np.hypot(yy - cy, xx - cx)
        return (rr >= r0) & (rr < r1)

    lab[:, ring(12, 12, 4, 7)] = 1  # a ring: its centre closed
    lab[1:3, ring(12, 34, 7, 9)] = 2  # a ring round label 3 and a ring inside it
    lab[1:3, ring(12, 34, 2.5, 4)] = 3
    lab[1, 12, 34] = 4  # label 4 alone in label 3's hole
    lab[:, 28:36, 4:20] = 5  # a block with a notch open to its edge (not a hole)
    lab[:, 30:34, 4:10] = 0
    speck = (rng.random((nz, ny, nx)) < 0.3) & (yy > 36)[None]
    lab[speck & (lab == 0)] = 6  # speckle: many small enclosed gaps
    lab[:, 26, 40:47] = 7  # a box one voxel thin in y
    objs = []
    for q in range(1, lab.max() + 1):
        idx = np.argwhere(lab == q)
        lo, hi = idx.min(axis=0), idx.max(axis=0) + 1
        objs.append(tuple(slice(a, b) for a, b in zip(lo, hi, strict=True)))
    ref = lab.copy()
    _fill_holes_python(ref, objs)
    got = lab.copy()
    bounds = np.array([[x for sl in bb for x in (sl.start, sl.stop)] for bb in objs])
    n_set = fill_slice_holes(got, bounds.astype(np.int64))
    np.testing.assert_array_equal(got, ref)
    assert n_set == int(np.count_nonzero(got != lab))
    assert got[0, 12, 12] == 1
    assert got[1, 12, 34] == 4
    assert got[1, 10, 34] == 2  # the inner ring's hole: closed by the outer ring (label order)
    assert got[0, 32, 6] == 0  # the notch open to the box's edge stays open


def test_row_maxima_equal_numpy():
    from chainshape.contour.segment import _row_maxima

    a = np.random.default_rng(3).normal(size=(3, 7, 33)).astype(np.float32)
    a[1, 2, 5] = np.nan  # NaN is never the maximum (the row's others are)
    a[2, 4] = np.nan  # a row of NaNs: -inf, below every threshold
    ref = np.nanmax(np.where(np.isnan(a), -np.inf, a), axis=2)
    got = _row_maxima(a)
    np.testing.assert_array_equal(got, ref)
    assert got.dtype == np.float32
    assert got[2, 4] == -np.inf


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
    # the residual not kept: made on first access, and box by box: the same values
    c = segment(
        st, voxel_um=(0.5, 0.2, 0.2), bead_diameter_um=1.48, engine="numba", keep_residual=False
    )
    assert not isinstance(c._residual, np.ndarray)
    assert isinstance(b._residual, np.ndarray)  # kept by default
    box = (slice(3, 9), slice(40, 71), slice(0, 128))
    np.testing.assert_array_equal(c.residual_in(box), b.residual[box])
    open_box = (slice(None, 4), slice(None), slice(100, None))  # open ends as NumPy reads them
    np.testing.assert_array_equal(c.residual_in(open_box), b.residual[open_box])
    np.testing.assert_array_equal(c.residual, b.residual)
    assert c.shape == st.shape
    np.testing.assert_allclose(b.smoothed, a.smoothed, atol=1e-4)
    assert [c.bbox for c in a.candidates] == [c.bbox for c in b.candidates]
    assert len(a.candidates) == 1


# --------------------------------------------------------------------------- geodesic path


def _rows_of(g):
    """(nbr, wt, deg) rows of neighbours of a SciPy CSR graph, the order of each row reversed
    (the search does not depend on it)."""
    n = g.shape[0]
    deg = np.diff(g.indptr).astype(np.int64)
    nbr = np.zeros((n, max(deg.max(), 1)), dtype=np.int64)
    wt = np.zeros(nbr.shape)
    for a in range(n):
        lo, hi = g.indptr[a], g.indptr[a + 1]
        nbr[a, : hi - lo] = g.indices[lo:hi][::-1]
        wt[a, : hi - lo] = g.data[lo:hi][::-1]
    return nbr, wt, deg


def _dijkstra_rows(g, start):
    from chainshape.contour._kernels import _dijkstra_rows

    n = g.shape[0]
    dist, pred = np.empty(n), np.empty(n, dtype=np.int64)
    work = np.empty(n + 3, np.int64), np.empty(n + 3), np.empty(n, np.int64)
    far, reached = _dijkstra_rows(*_rows_of(g), start, dist, pred, *work)
    return dist, pred, far, reached


def test_dijkstra_rows_equals_scipy():
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    rng = np.random.default_rng(31)
    n = 300
    a, b = rng.integers(0, n, 1500), rng.integers(0, n, 1500)
    keep = a != b
    a, b = a[keep], b[keep]
    w = rng.uniform(0.1, 5.0, a.size)
    g = coo_matrix((w, (a, b)), shape=(n, n)).tocsr()
    g = g.maximum(g.T).tocsr()  # undirected, one weight per pair
    g.sort_indices()
    ref, ref_pred = dijkstra(g, directed=True, indices=0, return_predecessors=True)
    dist, pred, far, reached = _dijkstra_rows(g, 0)
    assert np.isfinite(ref).sum() > 250
    # shortest-path costs are unique: the same sums along the same kind of paths, to rounding
    np.testing.assert_allclose(dist, ref, rtol=1e-12)
    reached_nodes = np.flatnonzero(np.isfinite(ref) & (np.arange(n) != 0))
    assert (pred[np.isinf(ref)] == -1).all()
    assert pred[0] == -1
    # each predecessor lies on a shortest path: cost(pred) + edge = cost
    np.testing.assert_allclose(
        dist[pred[reached_nodes]] + np.asarray(g[pred[reached_nodes], reached_nodes]).ravel(),
        dist[reached_nodes],
        rtol=1e-12,
    )
    assert reached == np.isfinite(dist).sum()
    assert far == np.argmax(np.where(np.isfinite(dist), dist, -1))


def _dijkstra_ties_python(g, start):
    """Dijkstra settling the unsettled node of the least (cost, number) each time and keeping
    the first predecessor of the least cost: the order that _dijkstra_rows follows."""
    n = g.shape[0]
    dist = np.full(n, np.inf)
    pred = np.full(n, -1)
    done = np.zeros(n, dtype=bool)
    dist[start] = 0.0
    order = []
    while True:
        open_ = np.flatnonzero(~done & np.isfinite(dist))
        if open_.size == 0:
            return dist, pred, order
        f = open_[np.lexsort((open_, dist[open_]))[0]]
        done[f] = True
        order.append(f)
        for e in range(g.indptr[f], g.indptr[f + 1]):
            h, nd = g.indices[e], dist[f] + g.data[e]
            if nd < dist[h]:
                dist[h], pred[h] = nd, f


def test_dijkstra_rows_breaks_ties_by_node_number():
    from scipy.sparse import coo_matrix

    # small integer step costs: many paths of equal cost, so that the predecessors and the far
    # node follow from the order of equal costs alone (which the heap must keep exactly)
    rng = np.random.default_rng(33)
    n = 400
    a, b = rng.integers(0, n, 1600), rng.integers(0, n, 1600)
    keep = a != b
    g = coo_matrix((rng.integers(1, 4, keep.sum()).astype(float), (a[keep], b[keep])), (n, n))
    g = g.tocsr()
    g = g.maximum(g.T).tocsr()
    g.sort_indices()
    far_ties = 0
    for start in range(0, n, 20):
        ref, ref_pred, order = _dijkstra_ties_python(g, start)
        dist, pred, far, reached = _dijkstra_rows(g, start)
        np.testing.assert_array_equal(dist, ref)
        np.testing.assert_array_equal(pred, ref_pred)
        assert reached == len(order)
        assert far == np.argmax(np.where(np.isfinite(ref), ref, -1))
        far_ties += np.sum(ref == ref[far]) > 1
    assert far_ties > 3  # starts whose farthest cost is shared by several nodes


def _path_cost(path_vox, dt, v):
    """Sum of the step costs length / (DT_mean**2 + 1e-3) along a voxel path."""
    steps = np.diff(path_vox, axis=0) * v
    dd = 0.5 * (dt[tuple(path_vox[:-1].T)] + dt[tuple(path_vox[1:].T)])
    return float(np.sum(np.linalg.norm(steps, axis=1) / (dd**2 + 1e-3)))


def _far_ends_python(mask, dt, v):
    """The reference's ends a, b (flat indices) and cost a -> b of the initial path."""
    from chainshape.contour.centerline import _geodesic_python

    flat = np.flatnonzero(mask)
    start = int(np.argmax(dt.ravel()[flat]))
    dist, _ = _geodesic_python(mask, dt, v, start)
    a = int(np.argmax(np.where(np.isfinite(dist), dist, -1)))
    dist, _ = _geodesic_python(mask, dt, v, a)
    b = int(np.argmax(np.where(np.isfinite(dist), dist, -1)))
    return flat[a], flat[b], float(dist[b])


def test_medial_path_stride_1_is_the_references_geodesic():
    from scipy import ndimage as ndi

    from chainshape.contour._kernels import medial_path

    mask = _smooth_field(11, shape=(6, 30, 40)) > 0.3
    lab, _ = ndi.label(mask, structure=np.ones((3, 3, 3)))
    mask = lab == np.argmax(np.bincount(lab.ravel())[1:]) + 1  # the largest region
    v = np.array([0.5, 0.2, 0.2])
    dt = ndi.distance_transform_edt(np.pad(mask, 1), sampling=v)[1:-1, 1:-1, 1:-1]
    assert mask.sum() > 200
    path = np.empty(mask.size, dtype=np.int64)
    m = medial_path(mask, dt, v, np.zeros(3, np.int64), np.ones(3, np.int64), path)
    a, b, cost = _far_ends_python(mask, dt, v)
    assert path[0] == a
    assert path[m - 1] == b
    vox = np.column_stack(np.unravel_index(path[:m], mask.shape))
    assert mask[tuple(vox.T)].all()
    assert (np.abs(np.diff(vox, axis=0)).max(axis=1) == 1).all()  # 26-neighbours
    # a shortest path: its cost is the reference's shortest cost, to rounding of the sums
    assert _path_cost(vox, dt, v) == pytest.approx(cost, rel=1e-12)


def _hairpin_mask(gap):
    """Two parallel bars (z, y, x) joined at one end, ``gap`` voxels apart, and its transform."""
    from scipy import ndimage as ndi

    mask = np.zeros((5, 40, 60), dtype=bool)
    mask[1:4, 4:12, 5:55] = True
    mask[1:4, 12 + gap : 20 + gap, 5:55] = True
    mask[1:4, 4 : 20 + gap, 45:55] = True  # the bend
    v = np.array([0.5, 0.2, 0.2])
    dt = ndi.distance_transform_edt(np.pad(mask, 1), sampling=v)[1:-1, 1:-1, 1:-1]
    return mask, dt, v


@pytest.mark.parametrize("gap", [1, 2])
def test_medial_path_sub_lattice_goes_round_a_narrow_hairpin(gap):
    from chainshape.contour._kernels import medial_path

    mask, dt, v = _hairpin_mask(gap)
    path = np.empty(mask.size, dtype=np.int64)
    origin = np.array([0, 7, 3])  # an odd origin: the sub-lattice is on the stack's grid
    m = medial_path(mask, dt, v, origin, np.array([1, 2, 2]), path)
    vox = np.column_stack(np.unravel_index(path[:m], mask.shape))
    # every node on the sub-lattice of the stack grid, every step one sub-lattice step
    assert ((vox[:, 1:] + origin[1:]) % 2 == 0).all()
    np.testing.assert_array_equal(np.abs(np.diff(vox, axis=0)).max(axis=0), [1, 2, 2])
    # no step across the gap: the path runs down one arm, round the bend and back along the
    # other (both ends at the open side, x < 12), about twice the arm length (40 voxels of
    # 0.2 um each way, plus the bend)
    assert vox[0, 2] < 12
    assert vox[-1, 2] < 12
    assert (vox[0, 1] < 12) != (vox[-1, 1] < 12)
    length = np.linalg.norm(np.diff(vox, axis=0) * v, axis=1).sum()
    assert length > 2 * 40 * 0.2
    # and close to the full lattice's (stride 1) medial path
    m1 = medial_path(mask, dt, v, origin, np.ones(3, np.int64), path)
    vox1 = np.column_stack(np.unravel_index(path[:m1], mask.shape))
    length1 = np.linalg.norm(np.diff(vox1, axis=0) * v, axis=1).sum()
    # the sub-lattice path zig-zags by up to one node spacing (0.4 um) about the full one
    assert length == pytest.approx(length1, rel=0.1)


def test_medial_path_falls_back_where_the_sub_lattice_breaks_the_object():
    from chainshape.contour._kernels import medial_path
    from chainshape.contour.centerline import _Crop, _initial_path

    # two blocks joined by a one-voxel bridge at odd y and x: no sub-lattice node on it
    mask = np.zeros((3, 20, 40), dtype=bool)
    mask[:, 2:18, 2:18] = True
    mask[:, 2:18, 23:38] = True
    mask[:, 9, 18:23] = True
    v = np.array([0.5, 0.2, 0.2])
    dt = np.ones(mask.shape)
    path = np.empty(mask.size, dtype=np.int64)
    assert medial_path(mask, dt, v, np.zeros(3, np.int64), np.array([1, 2, 2]), path) == -1
    img = mask.astype(np.float32)
    p = _initial_path(_Crop(img, img, mask, np.zeros(3), v, False), "numba", 1.48)
    # the path on every voxel (stride 1) crosses the bridge: from one block to the other
    assert p[:, 0].min() < 18 * 0.2
    assert p[:, 0].max() > 23 * 0.2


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


def _object_core(seed):
    """A segmented buckled chain's crop, the chain, and the start curve of the refinement: its
    smoothed initial path, ends dropped."""
    from chainshape.contour.centerline import _initial_path, _lsq_curve

    crop, ch = _object_crop(seed=seed)
    return crop, ch, _lsq_curve(_initial_path(crop, "numba"), 1.48, "numba")[100:-100]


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
        _lateral_half_width,
        _refine_points,
    )
    from chainshape.curves import arclength

    crop, ch, core = _object_core(22)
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


def test_refinement_continued_equals_one_run():
    from chainshape.contour.centerline import _refine_points

    crop, _, core = _object_core(21)
    for engine in ("python", "numba"):
        p4, d4 = _refine_points(crop, core, 1.48, 4, 1.48, engine)
        p2, _ = _refine_points(crop, core, 1.48, 2, 1.48, engine)
        p22, d22 = _refine_points(crop, p2, 1.48, 2, 1.48, engine, resample=False)
        # the same iterations on the same numbers: identical (a resampling of the points
        # before the continued iterations would move them by ~1e-3 um)
        np.testing.assert_array_equal(p22, p4)
        np.testing.assert_array_equal(d22, d4)


@pytest.mark.parametrize(
    ("passes", "pass_iter", "coarse"), [(0, 2, False), (1, 1, True), (2, 2, False)]
)
def test_ridge_tail_kernel_equals_the_reference(passes, pass_iter, coarse):
    from chainshape.contour.centerline import (
        _refine_points,
        _ridge_result,
    )

    crop, ch, core = _object_core(23)
    pts, dense = _refine_points(crop, core, 1.48, 2, 1.48, "numba")
    kw = dict(d=1.48, knot=1.48, sampling_um=0.1, passes=passes, pass_iter=pass_iter, coarse=coarse)
    a = _ridge_result(crop, pts, dense, engine="python", **kw)
    b = _ridge_result(crop, pts, dense, engine="numba", **kw)
    assert b.points_um.shape == a.points_um.shape
    # the same steps; the reference normalises tangents with np.linalg.norm and interpolates
    # float32 samples with SciPy (summed in another order): differences of rounding, grown
    # through at most 2 x 2 refinement iterations to far below 1e-6 um
    np.testing.assert_allclose(b.points_um, a.points_um, atol=1e-6)
    np.testing.assert_allclose(b.s_um, a.s_um, atol=1e-6)
    np.testing.assert_allclose(b.tips_um, a.tips_um, atol=1e-6)
    assert b.length_um == pytest.approx(a.length_um, abs=1e-6)
    if coarse:  # the provisional ridge has no fit residual
        assert np.isnan(a.fit_rms_um)
        assert np.isnan(b.fit_rms_um)
    else:
        assert b.fit_rms_um == pytest.approx(a.fit_rms_um, abs=1e-9)
    assert b.n_beads == a.n_beads
    # and the result is the chain: its length within the ridge route's 2 % of the truth
    assert a.length_um == pytest.approx(ch.length_um, rel=0.02)


def test_provisional_ridge_then_final_equals_ridge_centerline():
    from chainshape.contour.centerline import RidgeFit, ridge_centerline

    crop, ch = _object_crop(seed=24)
    ref = ridge_centerline(crop, bead_diameter_um=1.48, engine="numba")
    fit = RidgeFit(crop, d=1.48, knot=1.48, sampling_um=0.1, engine="numba")
    prov = fit.provisional()
    fin = fit.final()
    # the final ridge continues the provisional one's iterations: the same numbers as one
    # uninterrupted run
    np.testing.assert_array_equal(fin.points_um, ref.points_um)
    assert fin.length_um == ref.length_um
    assert fin.fit_rms_um == ref.fit_rms_um
    # the provisional one (1 iteration, one round of tips with 1 more) is the same curve to a small
    # fraction of d: what the hybrid route's tests (0.35 d, 0.75 d) need
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(fin.points_um).query(prov.points_um)
    assert dist.max() < 0.05 * 1.48
    assert abs(prov.length_um - fin.length_um) < 0.1 * 1.48
    assert prov.length_um == pytest.approx(ch.length_um, rel=0.03)


def test_nearest_vertices_equals_kdtree():
    from scipy.spatial import cKDTree

    from chainshape.contour._kernels import nearest_vertices

    rng = np.random.default_rng(5)
    poly = np.cumsum(rng.normal(0, 0.01, (3000, 3)), axis=0)
    pts = poly[::37] + rng.normal(0, 0.3, (poly[::37].shape[0], 3))
    dist, idx = np.empty(pts.shape[0]), np.empty(pts.shape[0], dtype=np.int64)
    nearest_vertices(pts, poly, dist, idx)
    d_ref, i_ref = cKDTree(poly).query(pts)
    np.testing.assert_allclose(dist, d_ref, rtol=1e-12)  # the same sums, one sqrt each
    np.testing.assert_array_equal(idx, i_ref)  # random points: no ties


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


@pytest.mark.parametrize("stride", [1, 3, 7])
def test_far_fraction_of_every_stride_th_voxel_equals_kdtree(stride):
    from scipy.spatial import cKDTree

    from chainshape.contour._kernels import far_fraction

    rng = np.random.default_rng(8)
    mask = rng.random((6, 30, 50)) < 0.4
    origin = np.array([1.0, 3.0, 2.0])
    vox = np.array([0.5, 0.2, 0.2])
    t = np.linspace(0, 1, 400)
    line = np.column_stack([1.0 + 9 * t, 1.2 + 4 * t**2, 1.0 + 2 * t])
    r = 1.2
    got = far_fraction(mask, origin, vox, line, r, stride, float("nan"))
    idx = np.argwhere(mask)[::stride]  # raster order, every stride-th voxel
    xyz = (idx[:, ::-1] + origin[::-1]) * vox[::-1]
    dist, _ = cKDTree(line).query(xyz)
    # the same distances to the same vertices (a voxel at exactly r: probability ~0)
    assert got == np.mean(dist > r)
    assert 0.05 < got < 0.95


@pytest.mark.parametrize("engine", ["python", "numba"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_masked_maxima_equal_peak_local_max(seed, engine):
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
        got = _masked_maxima(G, mask, fp, thr, engine)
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
    got = _masked_maxima(flat, obj, fp, 0.5, engine)
    np.testing.assert_array_equal(got, ref[np.lexsort(ref.T[::-1])])


@pytest.mark.parametrize("seed", [0, 1])
def test_masked_maxima_footprints_without_x_neighbours(seed):
    from chainshape.contour.centerline import _masked_maxima

    # footprints without one or both x neighbours (the kernel's x pre-test left out on
    # that side): the kernel's maxima are the reference's
    G = _smooth_field(seed, shape=(9, 40, 44))
    mask = _smooth_field(seed + 10, shape=(9, 40, 44)) > -0.2
    no_x = np.zeros((3, 3, 1), dtype=bool)
    no_x[1, :, 0] = no_x[:, 1, 0] = True
    right = np.ones((1, 3, 3), dtype=bool)
    right[0, :, 0] = False
    left = right[:, :, ::-1].copy()
    for fp in (no_x, right, left):
        ref = _masked_maxima(G, mask, fp, 0.3, "python")
        assert ref.shape[0] > 3
        np.testing.assert_array_equal(_masked_maxima(G, mask, fp, 0.3, "numba"), ref)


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


# --------------------------------------------------------------------------- bead route kernels


@pytest.mark.parametrize("order", ["C", "F"])
def test_mask_bbox_equals_numpy(order):
    from chainshape.contour.centerline import _mask_bbox

    for seed, thr in [(3, 1.2), (4, 2.5), (5, 9.0)]:
        mask = np.asarray(_smooth_field(seed, shape=(6, 30, 41)) > thr, order=order)
        nz = [
            np.flatnonzero(mask.any(axis=tuple(a for a in range(3) if a != ax))) for ax in range(3)
        ]
        got = _mask_bbox(mask)
        if nz[0].size == 0:
            assert got is None
            continue
        assert got.tolist() == [x for i in nz for x in (int(i[0]), int(i[-1]) + 1)]
    one = np.zeros((3, 4, 5), dtype=bool, order=order)
    one[2, 0, 4] = True
    assert _mask_bbox(one).tolist() == [2, 3, 0, 1, 4, 5]


@pytest.mark.parametrize("is2d", [False, True])
def test_masked_gaussian_equals_scipy_at_the_mask(is2d):
    from scipy import ndimage as ndi

    from chainshape.contour._kernels import masked_gaussian
    from chainshape.contour.centerline import _gaussian_weights, _mask_bbox

    shape = (1, 40, 47) if is2d else (9, 40, 47)
    rng = np.random.default_rng(6)
    img = rng.normal(size=shape).astype(np.float32)
    mask = _smooth_field(7, shape=shape) > 0.8
    bbox = _mask_bbox(mask)
    sig = [0.0 if is2d else 0.6, 1.5, 1.4]
    reach = [int(3.0 * s + 0.5) for s in sig]
    # a box around the mask, cut by the crop's edges on some sides
    lo = np.array([max(bbox[2 * a] - r, 0) for a, r in enumerate(reach)], dtype=np.int64)
    hi = np.array(
        [min(bbox[2 * a + 1] + r, n) for a, (r, n) in enumerate(zip(reach, shape, strict=True))]
    )
    box = tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))
    ws = [np.ones(1) if s == 0 else _gaussian_weights(s, 3.0) for s in sig]
    G, P1, P2 = (np.full(tuple(hi - lo), np.nan, dtype=np.float32) for _ in range(3))
    masked_gaussian(img, lo, hi.astype(np.int64), mask, bbox, *ws, G, P1, P2)
    ref = ndi.gaussian_filter(img[box], sig, mode="constant", truncate=3.0)
    m = mask[box]
    assert m.sum() > 50
    # the same float64 sums in the same order, rounded to float32 after each pass: equal
    np.testing.assert_array_equal(G[m], ref[m])


def test_merge_close_equals_python():
    from chainshape.contour._kernels import merge_close

    rng = np.random.default_rng(8)
    xyz = rng.uniform(0, 3, size=(40, 3))
    order = rng.permutation(40)
    close = np.sqrt(((xyz[:, None, :] - xyz[None, :, :]) ** 2).sum(axis=2)) < 0.7
    ref = np.zeros(40, dtype=bool)
    for i in order:
        if not (close[i] & ref).any():
            ref[i] = True
    got = np.empty(40, dtype=bool)
    merge_close(xyz, order, 0.7, got)
    assert 3 < ref.sum() < 40
    np.testing.assert_array_equal(got, ref)


@pytest.mark.parametrize("is2d", [False, True])
def test_bead_box_and_merged_centres_equal_numpy(is2d):
    from chainshape.contour._kernels import bead_box, merged_centres
    from chainshape.contour.centerline import _bead_box, _bead_geometry, _bead_xyz

    shape = (1, 40, 47) if is2d else (9, 40, 47)
    mask = _smooth_field(3, shape=shape) > 1.2
    vox = np.array([0.5, 0.2, 0.2])
    crop = _Crop(mask.astype(np.float32), mask, mask, np.array([4.0, 10.0, 20.0]), vox, is2d)
    geo = _bead_geometry(1.48, tuple(vox), is2d)
    nz = [np.flatnonzero(mask.any(axis=tuple(a for a in range(3) if a != ax))) for ax in range(3)]
    bbox = [x for i in nz for x in (int(i[0]), int(i[-1]) + 1)]
    lo, box = _bead_box(crop, geo, bbox)
    got = np.empty(12, dtype=np.int64)
    assert bead_box(mask, geo["reach_vox"], got)
    # integer box arithmetic: equal; the reach cut by the crop's edges on some sides
    assert got.tolist() == bbox + lo.tolist() + [b.stop for b in box]
    assert not bead_box(np.zeros(shape, dtype=bool), geo["reach_vox"], got)
    # centres (some closer than d / 2) to um and merged, as locate_beads' reference does it
    rng = np.random.default_rng(9)
    c = rng.uniform(0, 8, size=(30, 3)) * [0 if is2d else 1, 4, 4]
    gval = rng.permutation(30).astype(np.float64)
    xyz = _bead_xyz(crop, c)
    close = np.sqrt(((xyz[:, None, :] - xyz[None, :, :]) ** 2).sum(axis=2)) < 0.74
    keep = np.zeros(30, dtype=bool)
    for i in np.argsort(-gval):
        if not (close[i] & keep).any():
            keep[i] = True
    ref = xyz[keep]
    out = merged_centres(c, gval, crop.origin_vox, vox, is2d, 0.74)
    assert 3 < ref.shape[0] < 30
    # the same products and sums: equal
    np.testing.assert_array_equal(out, ref)


@pytest.mark.parametrize("n", [3, 4, 5, 12])
def test_bead_curve_equals_scipy_spline(n):
    from chainshape.contour.centerline import _bead_centerline

    d = 1.48
    ch = m.buckled_chain(n, wavelength_um=7, amplitude_um=0.8, center_um=(6.3, 5.1, 2.7))
    beads = ch.beads_um + np.random.default_rng(n).normal(0, 0.05, size=(n, 3))
    a = _bead_centerline(beads, d, 0.1, "beads", [], engine="python")
    b = _bead_centerline(beads, d, 0.1, "beads", [], engine="numba")
    # the same collocation system solved by another elimination (SciPy: LAPACK's banded LU)
    # and the same basis summed in another order: rounding, ~cond * 1e-16 * 10 um < 1e-12 um
    for f in ("points_um", "s_um", "tips_um", "beads_um"):
        np.testing.assert_allclose(getattr(b, f), getattr(a, f), rtol=0, atol=1e-10)
    assert b.length_um == pytest.approx(a.length_um, rel=1e-12)
    assert b.fit_rms_um == a.fit_rms_um
    assert b.n_beads == a.n_beads == n
    # and the curve passes through the beads
    dist = np.min(np.linalg.norm(b.points_um[None] - beads[:, None], axis=2), axis=1)
    assert dist.max() < 0.06  # points every 0.1 um: a bead within half a step of one


def test_bead_curve_declines_repeated_points():
    from chainshape.contour._kernels import bead_curve

    beads = np.array([[0.0, 0, 0], [1.5, 0, 0], [1.5, 0, 0], [3.0, 0.2, 0], [4.5, 0, 0]])
    ok, *_ = bead_curve(beads, 1.48, 0.74, 0.01, 0.1, np.empty((2, 3)))
    assert not ok


@pytest.mark.parametrize("is2d", [False, True])
def test_ring_median_ratio_equals_numpy(is2d):
    from scipy import ndimage as ndi

    from chainshape.contour.centerline import _ring_median_ratio

    vox = np.array([0.5, 0.2, 0.2])
    d = 1.48
    zc = 0.0 if is2d else 2.7
    ch = m.buckled_chain(7, wavelength_um=7, amplitude_um=0.8, center_um=(6.3, 5.1, zc))
    shape = (1, 56, 64) if is2d else (12, 56, 64)
    img = m.render_stack([ch], shape=shape, voxel_um=vox, seed=3).astype(np.float32) - 5
    sm = ndi.gaussian_filter(img, [0 if is2d else 0.5, 0.5, 0.5]).astype(np.float32)
    origin = np.array([0.0, 2.0, 3.0])
    crop = _Crop(img, sm, img > 30, origin, vox, is2d)
    beads = ch.beads_um.copy()
    if not is2d:
        beads[6] = beads[5] + [0.05, 0.05, 1.4]  # a steep pair: the other normal (t x ey)
    a = _ring_median_ratio(crop, beads, d, "python")
    b = _ring_median_ratio(crop, beads, d, "numba")
    # float32 samples of the same trilinear interpolation at the same points to rounding
    # (summed in another order): ratios to a few float32 ulps
    assert b == pytest.approx(a, rel=1e-6)
    assert 0.3 < a < 1.0


# --------------------------------------------------------------------------- path: crop, distance


@pytest.mark.parametrize("pad_z", [True, False])
def test_distance_inside_equals_scipy(pad_z):
    from chainshape.contour._kernels import distance_inside
    from chainshape.contour.segment import _distance_python

    v = np.array([0.5, 0.2, 0.3])
    rng = np.random.default_rng(41)
    shape = (7, 33, 41) if pad_z else (1, 33, 41)
    # smooth blobs (thick objects) and salt-and-pepper masks (many short runs), touching the
    # box's faces
    masks = (
        _smooth_field(42, shape=shape) > -0.3,
        rng.random(shape) < 0.7,
        np.ones(shape, dtype=bool),
    )
    for q, mask in enumerate(masks):
        dt = np.empty(mask.shape)
        distance_inside(mask, v, pad_z, dt)
        ref = _distance_python(mask, v, pad_z)
        assert ref.max() > (2 * v.max() if q != 1 else 0)  # deep inside: terms of all passes
        # both exact Euclidean transforms, the squares summed in the same order (z, y, x):
        # equal but for the rounding of equally near background voxels
        np.testing.assert_allclose(dt, ref, rtol=1e-12, atol=0)
        assert (dt[~mask] == 0).all()


@pytest.mark.parametrize("b", [1, 2])
def test_object_mask_distance_equals_labels_window(b):
    from chainshape.contour.segment import _distance_python, _labels_window, _object_distance

    rng = np.random.default_rng(43 + b)
    grid = rng.integers(0, 3, size=(4, 12, 15)).astype(np.int32)
    # for b = 2 an odd remainder: the last binned row and column repeated
    full_yx = (12 * b + b - 1, 15 * b + b - 1)
    v = (0.5, 0.2, 0.2)
    for bb in [
        (slice(0, 4), slice(0, full_yx[0]), slice(0, full_yx[1])),
        (slice(1, 3), slice(3, full_yx[0] - 2), slice(5, full_yx[1])),
    ]:
        for lab in (1, 2):
            mask, dt = _object_distance(grid, b, bb, lab, v, True)
            ref_mask = _labels_window(grid, b, bb, full_yx) == lab
            np.testing.assert_array_equal(mask, ref_mask)
            np.testing.assert_allclose(dt, _distance_python(ref_mask, v, True), rtol=1e-12)


def _two_object_segmentation():
    from chainshape.contour.segment import segment

    vox = (0.5, 0.2, 0.2)
    chs = [
        m.buckled_chain(9, wavelength_um=8, amplitude_um=0.7, center_um=(10.0, 10.0, 5.0)),
        m.straight_chain(6, center_um=(13.0, 17.5, 5.0), angle_deg=10),
    ]
    st = m.render_stack(chs, shape=(20, 128, 128), voxel_um=vox, seed=44)
    seg = segment(st, voxel_um=vox, bead_diameter_um=1.48, engine="numba")
    assert len(seg.candidates) == 2
    return seg, vox


def test_crop_kernels_equal_the_numpy_crop():
    import dataclasses

    from chainshape.contour.extract import _crop

    seg, vox = _two_object_segmentation()
    for obj in seg.candidates:
        a = _crop(seg, obj, vox, 1.48, False, "numba")
        ref = dataclasses.replace(seg, engine="numba")
        ref.__dict__["labels"] = seg.labels  # the full labels: the reference's own path
        b = _crop(ref, obj, vox, 1.48, False, "python")
        # the other object lies in the box: its voxels are zeroed in both
        assert ((b.img == 0) & ~b.mask).sum() > 100
        np.testing.assert_array_equal(a.img, b.img)
        np.testing.assert_array_equal(a.mask, b.mask)
        # the same float64 sums in the same order, float32 between the passes (SciPy's):
        # equal to the bit
        np.testing.assert_array_equal(a.smooth, b.smooth)


def test_object_crop_equals_the_upsampled_labels():
    from scipy import ndimage as ndi

    from chainshape.contour._kernels import gaussian_separable, object_crop
    from chainshape.contour.extract import _crop_weights

    rng = np.random.default_rng(46)
    b = 2
    # an odd full grid: its last column and row lie beyond the binned grid (edge repeated)
    full = (7, 23, 31)
    labels = rng.integers(0, 4, size=(7, 11, 15)).astype(np.int32)
    labels[rng.random(labels.shape) < 0.5] = 0
    up = np.repeat(np.repeat(labels, b, axis=1), b, axis=2)
    up = np.pad(up, ((0, 0), (0, max(full[1] - up.shape[1], 0)), (0, 0)), mode="edge")
    up = np.pad(up, ((0, 0), (0, 0), (0, max(full[2] - up.shape[2], 0))), mode="edge")
    up = up[:, : full[1], : full[2]]
    residual = rng.normal(size=full).astype(np.float32)
    # each label's box on the full grid (the labels here are not connected objects: a box
    # per label value holds all its voxels, as each object's box does in a segmentation)
    object_boxes = np.array(
        [[x for sl in bb for x in (sl.start, sl.stop)] for bb in ndi.find_objects(up)],
        dtype=np.int64,
    )
    # boxes inside, at the first and at the last voxels of every axis, one voxel wide
    for z0, z1, y0, y1, x0, x1 in [
        (1, 6, 3, 17, 5, 26),
        (0, 7, 0, 23, 0, 31),
        (2, 3, 20, 23, 29, 31),
        (0, 2, 0, 1, 30, 31),
    ]:
        for label in (1, 3):
            shp = (z1 - z0, y1 - y0, x1 - x0)
            img = residual[z0:z1, y0:y1, x0:x1].copy()  # the crop's residual
            mask = np.zeros(shp, dtype=bool)
            sm = np.empty(shp, dtype=np.float32)
            w = _crop_weights(False)
            whole = np.array([[z0, z1, y0, y1, x0, x1]], dtype=np.int64)
            object_crop(labels, b, z0, y0, x0, label, whole, *w, img, mask, sm)
            # the labels read only where the objects' boxes overlap the crop: the same crop
            img3 = residual[z0:z1, y0:y1, x0:x1].copy()
            mask3, sm3 = np.zeros(shp, dtype=bool), np.empty(shp, dtype=np.float32)
            object_crop(labels, b, z0, y0, x0, label, object_boxes, *w, img3, mask3, sm3)
            np.testing.assert_array_equal(img3, img)
            np.testing.assert_array_equal(mask3, mask)
            np.testing.assert_array_equal(sm3, sm)
            lab = up[z0:z1, y0:y1, x0:x1]
            ref = residual[z0:z1, y0:y1, x0:x1].copy()
            ref[(lab != 0) & (lab != label)] = 0.0
            np.testing.assert_array_equal(mask, lab == label)
            np.testing.assert_array_equal(img, ref)
            # each plane made before the smoothing reads it: the smoothing of the whole img
            # (the same sums in the same order: equal to the bit)
            sm_ref, tmp = np.empty_like(ref), np.empty_like(ref)
            gaussian_separable(ref, list(w), sm_ref, tmp, parallel=False)
            np.testing.assert_array_equal(sm, sm_ref)


def test_smooth_nearest_equals_the_separable_gaussian():
    from chainshape.contour._kernels import gaussian_separable, smooth_nearest
    from chainshape.contour.centerline import _gaussian_weights

    rng = np.random.default_rng(45)
    # the crops' shapes and ones thinner than the kernel along each axis (edges overlapping)
    for shape in ((6, 17, 23), (1, 9, 8), (3, 2, 11), (4, 13, 3), (2, 1, 1)):
        img = rng.normal(size=shape).astype(np.float32)
        for sigma, truncate in (
            ((0.5, 0.5, 0.5), 4.0),
            ((0.0, 0.5, 0.5), 4.0),
            ((1.2, 0.7, 2.0), 3),
            ((0.0, 0.0, 0.0), 4.0),
        ):
            w = [_gaussian_weights(s, truncate) for s in sigma]
            out = np.empty_like(img)
            smooth_nearest(img, *(np.empty(0) if x is None else x for x in w), out)
            ref, tmp2 = np.empty_like(img), np.empty_like(img)
            gaussian_separable(img, w, ref, tmp2, parallel=False)
            # the same terms in the same order: equal to the bit
            np.testing.assert_array_equal(out, ref)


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
                elif k == "wavelength_um":
                    # the minimisers (golden section vs SciPy's bounded Brent) stop at
                    # xatol = 1e-4 L: see _assert_same_undulation
                    assert rb[k] == pytest.approx(va, abs=3e-4 * s[-1], nan_ok=True), k
                elif k == "amplitude_um":
                    if np.isfinite(va):
                        u_ = pa["deflection_um"]
                        _assert_same_undulation(
                            s2,
                            u_,
                            (rb["wavelength_um"], rb[k]),
                            (ra["wavelength_um"], va),
                            xatol=1e-4 * s2[-1],
                        )
                    else:
                        assert np.isnan(rb[k]), k
                else:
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
    for got in (out, _undulation_numba(s, u, bead_diameter_um=d)):
        _assert_same_undulation(s, u, got, want, xatol=1e-4 * L)
    assert abs(want[0] - lam) < 0.1 * lam  # the fit finds the wave (the test means something)


def _amplitude_at(s, u, lam):
    """The reference's fit at one wavelength: amplitude of u ~ a sin + b cos + c + e s'."""
    k = 2 * np.pi / lam
    L = s[-1]
    A = np.column_stack([np.sin(k * s), np.cos(k * s), np.ones_like(s), (s - 0.5 * L) / L])
    coef = np.linalg.lstsq(A, u, rcond=None)[0]
    return float(np.hypot(coef[0], coef[1]))


def _assert_same_undulation(s, u, got, want, *, xatol):
    """Kernel (golden section) vs reference (SciPy's bounded Brent), both stopped at ``xatol``:
    each lies within ~xatol of the residual's minimum in the same bracket (golden section:
    the final bracket < 2 xatol; Brent: ~2 (xatol / 3 + sqrt(eps) lam)), so the wavelengths
    agree to 3 xatol; the amplitude then within the range the reference's fit spans over
    wavelengths that far apart (plus rounding)."""
    assert got[0] == pytest.approx(want[0], abs=3 * xatol)
    amps = [_amplitude_at(s, u, want[0] + f * xatol) for f in (-3.0, 0.0, 3.0)]
    slack = 1e-9 * max(amps)
    assert min(amps) - slack <= got[1] <= max(amps) + slack


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_beads_on_ridge_kernel_equals_the_reference(seed):
    from chainshape.contour.centerline import _beads_on_ridge

    rng = np.random.default_rng(seed)
    d = 1.48
    # a gently bent ridge and bead maxima near it (some in order, jittered; one off the line,
    # one between two beads on some seeds)
    t = np.linspace(0, 12 * d, 1200)
    full = np.column_stack([t, 0.8 * np.sin(t / 6.0), np.full_like(t, 5.0)])
    centres = full[np.linspace(60, 1140, 11).astype(int)] + rng.normal(0, 0.03, (11, 3))
    extra = [full[600] + [0.0, 1.4 * d, 0.0]]
    if seed == 1:
        extra.append(0.5 * (centres[3] + centres[4]))
    beads = np.concatenate([centres, np.array(extra)])[rng.permutation(11 + len(extra))]
    for length in (11 * d, 13.5 * d):
        a = _beads_on_ridge(beads, full, d, length, "python")
        b = _beads_on_ridge(beads, full, d, length, "numba")
        assert a[0] == b[0] == 1  # the maximum 1.4 d off the line
        np.testing.assert_array_equal(b[1], a[1])  # the same maxima in the same order
        # the same gaps summed the same way: equal to rounding (std vs 0.1 mean far apart)
        np.testing.assert_allclose(b[2], a[2], rtol=1e-12)
        assert a[3] == b[3] == (seed != 1 and length == 11 * d)
        assert b[4] == pytest.approx(a[4], rel=1e-12)


def test_percentile_finite_equals_numpy():
    from chainshape.contour._kernels import _percentile_finite

    rng = np.random.default_rng(9)
    for n in range(0, 40):
        for _ in range(5):
            x = rng.normal(0.6, 0.05, n)
            x[rng.random(n) < 0.2] = np.nan
            f = x[np.isfinite(x)]
            got = _percentile_finite(x, 80.0)
            if f.size == 0:
                assert np.isnan(got)
            else:  # the same order statistics and NumPy's lerp: equal to the bit
                assert got == np.percentile(f, 80)


# --------------------------------------------------------------------------- small glue kernels


@pytest.mark.parametrize("n", [0, 1, 7, 8, 9, 23, 128, 129, 300, 1000, 4097])
def test_numpy_sum_within_the_summation_bound_of_the_exact_sum(n):
    import math

    from chainshape.contour._kernels import numpy_sum

    rng = np.random.default_rng(n)
    x = rng.normal(size=n + 5) * rng.uniform(0.1, 10, size=n + 5)
    got = numpy_sum(x, 3, n)  # a window that starts inside the array
    exact = math.fsum(x[3 : 3 + n])
    # any order of n - 1 additions errs by at most (n - 1) eps sum |x| (first order); a
    # dropped or repeated element errs by ~|x|, 1e12 times more
    bound = max(n - 1, 0) * np.finfo(float).eps * float(np.abs(x[3 : 3 + n]).sum())
    assert abs(got - exact) <= bound + 1e-300
    # the pairwise summation's own error is far below the sequential bound for large n
    if n >= 1000:
        assert abs(got - exact) <= 64 * np.finfo(float).eps * float(np.abs(x[3 : 3 + n]).sum())


@pytest.mark.parametrize("n", [1, 2, 5, 12, 40])
def test_gap_rms_equals_numpy(n):
    from chainshape.contour._kernels import gap_rms

    rng = np.random.default_rng(n)
    beads = np.cumsum(rng.normal(1.0, 0.2, size=(n, 3)), axis=0)
    d = 1.48
    got = gap_rms(beads, d)
    if n < 2:
        assert np.isnan(got)
        return
    gaps = np.linalg.norm(np.diff(beads, axis=0), axis=1)
    ref = np.sqrt(np.mean((gaps - d) ** 2) / 2)
    # the same terms; the sums may be grouped differently: rounding only
    assert got == pytest.approx(ref, rel=1e-13)


def test_path_points_equal_unravel_index():
    from chainshape.contour._kernels import path_points

    rng = np.random.default_rng(5)
    shape = (7, 11, 13)
    path = rng.integers(0, np.prod(shape), size=50).astype(np.int64)
    origin = np.array([3.0, 20.0, 41.0])
    v = np.array([0.5, 0.2, 0.25])
    out = np.empty((40, 3))
    path_points(path, 40, shape[1], shape[2], origin, v, out)
    vox = np.unravel_index(path[:40], shape)
    ref = np.column_stack([(vox[2] + 41) * v[2], (vox[1] + 20) * v[1], (vox[0] + 3) * v[0]])
    # integer voxel + integer origin, one product: the same operations
    assert np.array_equal(out, ref)


@pytest.mark.parametrize("seed", range(6))
def test_chain_plane_equals_svd(seed):
    from chainshape.contour._kernels import chain_plane

    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, 80)
    # a buckled chain in a tilted plane (planar), or a helix-like 3D curve, or a straight one
    kind = seed % 3
    if kind == 0:
        pts = np.column_stack([10 * t, 2 * np.sin(2 * np.pi * t), 0 * t])
    elif kind == 1:
        pts = np.column_stack([10 * t, 2 * np.sin(2 * np.pi * t), 1.5 * np.cos(3 * t)])
    else:
        pts = np.column_stack([10 * t, 1e-4 * rng.normal(size=t.size), 0 * t])
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    c = pts @ R.T
    c = c - c.mean(axis=0)
    out = np.empty(4)
    chain_plane(c, out)
    _, sv, vt = np.linalg.svd(c, full_matrices=False)
    planar = sv[1] > 0.01 * sv[0]
    assert bool(out[0]) == planar
    assert kind != 2 or not planar  # the straight one is not planar (a test of the test)
    if planar:
        # the same direction up to its sign; the error scales as eps / (relative gap of the
        # two smaller squared singular values), here >= 1e-3
        assert abs(float(np.dot(out[1:], vt[2]))) == pytest.approx(1.0, abs=1e-10)
        assert np.linalg.norm(out[1:]) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_object_moments_equal_numpy(seed):
    from chainshape.contour._kernels import object_moments

    rng = np.random.default_rng(seed)
    shape = (9, 30, 40)
    # a tilted rod of voxels (a clear principal axis) plus scattered ones
    kk, jj, ii = np.meshgrid(*[np.arange(n) for n in shape], indexing="ij")
    rod = (np.abs(jj - 0.6 * ii - 3) < 2) & (np.abs(kk - 4) < 2)
    mask = rod | (rng.random(shape) < 0.01)
    dt = rng.random(shape) * mask
    v = np.array([0.5, 0.2, 0.25])
    z0, y0, x0 = 3, 17, 40
    out = np.empty(6)
    object_moments(mask, dt, z0, y0, x0, v, out)
    idx = np.argwhere(mask)
    xyz = np.column_stack(
        [(idx[:, 2] + x0) * v[2], (idx[:, 1] + y0) * v[1], (idx[:, 0] + z0) * v[0]]
    )
    cen = xyz.mean(axis=0)
    w, V = np.linalg.eigh(np.cov((xyz - cen).T))
    proj = (xyz - cen) @ V[:, -1]
    assert out[0] == idx.shape[0]
    # the same sums in the same (raster) order
    assert np.array_equal(out[1:4], cen)
    assert out[5] == dt.max()
    # the covariance summed in another order (NumPy: BLAS): the axis to ~1e-15 / (relative
    # gap to the second eigenvalue, here > 0.5), the spread (~15 um) to ~1e-13
    assert out[4] == pytest.approx(float(proj.max() - proj.min()), abs=1e-12)


def test_object_moments_of_tiny_objects():
    from chainshape.contour._kernels import object_moments

    v = np.array([0.5, 0.2, 0.2])
    out = np.empty(6)
    for n in (0, 1, 2):
        mask = np.zeros((1, 3, 3), dtype=bool)
        mask.flat[:n] = True
        object_moments(mask, mask.astype(float), 0, 0, 0, v, out)
        assert out[0] == n
        assert out[4] == 0.0
        assert np.isnan(out[1]) if n == 0 else out[1] == pytest.approx((n - 1) * 0.1)


@pytest.mark.parametrize(("dtype", "n"), [(np.uint16, 1001), (np.uint16, 1000), (np.uint8, 64)])
def test_median_abs_deviation_counted_equals_numpy(dtype, n):
    from chainshape.contour._kernels import median_abs_deviation_counted

    rng = np.random.default_rng(n)
    vmax = np.iinfo(dtype).max
    for lam in (3.0, 40.0, 0.3 * vmax):
        x = np.minimum(rng.poisson(lam, size=n), vmax).astype(np.float64)
        if n % 2 == 0:
            x[: n // 2] = np.floor(lam)  # an even sample whose median may fall between values
            x[n // 2 :] = np.floor(lam) + 1
        ref = np.median(np.abs(x - np.median(x)))
        # both medians of integers (or of halves) by counting: exactly np.median's value
        assert median_abs_deviation_counted(x.copy(), vmax) == ref


def test_values_above_equals_numpy_float32_comparison():
    from chainshape.contour._kernels import values_above

    rng = np.random.default_rng(4)
    a = rng.normal(size=(5, 20, 30)).astype(np.float32)
    thr = 0.1 + 1e-9  # between two float32 values: NumPy compares in float32 (NEP 50)
    t32 = np.float32(thr)
    a.flat[:3] = [np.nextafter(t32, np.float32(0)), t32, np.nextafter(t32, np.float32(1))]
    from chainshape.contour.segment import _row_maxima

    a[2, 5] = -1.0  # a row with nothing above the threshold: skipped, the same result
    a[3, 7, 4] = np.nan  # NaN is never above
    got = values_above(a, t32, _row_maxima(a))
    np.testing.assert_array_equal(got, a[a > thr])
    assert got.dtype == np.float32


def test_smooth_planes_in_runs_equal_the_separable_gaussian():
    from chainshape.contour._kernels import gaussian_separable, smooth_planes
    from chainshape.contour.centerline import _gaussian_weights

    rng = np.random.default_rng(46)
    # runs of planes cut anywhere (one plane, the kernel's reach across a cut), one plane
    for shape in ((37, 20, 31), (3, 16, 9), (1, 12, 14)):
        img = rng.normal(size=shape).astype(np.float32)
        for sigma in ((0.36, 0.44, 0.44), (0.0, 0.44, 0.44), (1.5, 0.8, 2.0)):
            w = [
                np.empty(0) if x is None else x for x in (_gaussian_weights(s, 3.0) for s in sigma)
            ]
            out = np.full_like(img, np.nan)
            cuts = sorted({0, 1, shape[0] // 3, shape[0] - 1, shape[0]})
            for k0, k1 in zip(cuts[:-1], cuts[1:], strict=True):
                smooth_planes(img, *w, out, k0, k1)
            ref, tmp = np.empty_like(img), np.empty_like(img)
            gaussian_separable(img, [None if x.size == 0 else x for x in w], ref, tmp)
            # the same terms in the same order: equal to the bit
            np.testing.assert_array_equal(out, ref)
