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
