"""Synthetic confocal renderer and chain generators (chainshape.contour.microscopy)."""

from __future__ import annotations

import numpy as np
import pytest

from chainshape.contour import microscopy as m
from labframe.errors import InputError

VOX = (0.5, 0.2, 0.2)


@pytest.mark.parametrize(
    "chain",
    [
        m.straight_chain(9, center_um=(10, 10, 5), angle_deg=33, elevation_deg=10),
        m.buckled_chain(12, wavelength_um=7, amplitude_um=1.1, center_um=(10, 10, 5)),
        m.s_shaped_chain(10, slope=0.2, cubic_per_um2=0.03, center_um=(10, 10, 5)),
        m.hairpin_chain(13, bend_radius_um=1.9, center_um=(10, 10, 5)),
        m.rotated_chain(8, psi_deg=-15, center_um=(10, 10, 5)),
    ],
)
def test_generated_beads_touch_and_lie_on_the_curve(chain):
    gaps = np.linalg.norm(np.diff(chain.beads_um, axis=0), axis=1)
    # neighbours at contact: the dense curve step is 2 nm, placement interpolates within it
    np.testing.assert_allclose(gaps, chain.bead_diameter_um, atol=1e-6)
    # every bead centre on the true curve (nearest dense vertex within one 2 nm step)
    dist = np.min(np.linalg.norm(chain.beads_um[:, None] - chain.curve_um[None], axis=2), axis=1)
    assert dist.max() < 2e-3
    # the curve runs from the first to the last bead centre
    np.testing.assert_allclose(chain.curve_um[0], chain.beads_um[0])
    np.testing.assert_allclose(chain.curve_um[-1], chain.beads_um[-1])
    # arc length >= chord sum (N - 1) d, equal for straight chains
    assert chain.centerline_length_um >= gaps.sum() - 1e-9


def test_straight_chain_geometry_is_exact():
    c = m.straight_chain(4, center_um=(1.0, 2.0, 3.0), angle_deg=90)
    np.testing.assert_allclose(
        c.beads_um[:, 1], [2 - 2.22, 2 - 0.74, 2 + 0.74, 2 + 2.22], atol=1e-9
    )
    np.testing.assert_allclose(c.beads_um[:, 0], 1.0, atol=1e-12)
    assert c.length_um == pytest.approx(4 * 1.48)


def test_single_bead_image_is_normalised_and_symmetric():
    # one solid bead, no noise: the image is the sphere (unit density) convolved with a
    # unit-area PSF, so its voxel sum times the voxel volume is the sphere volume
    x0, y0, z0 = 12.3, 11.9, 4.75
    img = m.render_stack(
        [np.array([[x0, y0, z0]])],
        shape=(20, 128, 128),
        voxel_um=VOX,
        noise=False,
        background_photons=0.0,
        signal_photons=1.0,
    )
    vol = img.sum() * np.prod(VOX)
    assert vol == pytest.approx(np.pi / 6 * 1.48**3, rel=2e-3)  # quadrature error of the disc
    # the intensity centroid is the bead centre (symmetric image)
    k, j, i = np.indices(img.shape)
    w = img / img.sum()
    assert (w * i).sum() * VOX[2] == pytest.approx(x0, abs=2e-3)
    assert (w * j).sum() * VOX[1] == pytest.approx(y0, abs=2e-3)
    assert (w * k).sum() * VOX[0] == pytest.approx(z0, abs=2e-3)


def test_bead_centre_value_matches_monte_carlo():
    # at a bead centre on a voxel centre the image is P(PSF displacement inside the sphere);
    # naive reference: 400 000 Gaussian samples (binomial std error < 3e-4)
    img = m.render_stack(
        [np.array([[6.0, 6.0, 5.0]])],
        shape=(20, 64, 64),
        voxel_um=VOX,
        noise=False,
        background_photons=0.0,
        signal_photons=1.0,
    )
    rng = np.random.default_rng(0)
    sig = np.array([0.25, 0.25, 0.7]) / m.FWHM_PER_SIGMA
    xyz = rng.normal(size=(400_000, 3)) * sig
    p_inside = np.mean(np.linalg.norm(xyz, axis=1) < 0.74)
    assert img[10, 30, 30] == pytest.approx(p_inside, abs=2e-3)  # + lateral quadrature error


def test_ring_bead_is_dark_in_the_middle():
    img = m.render_stack(
        [np.array([[6.0, 6.0, 5.0]])],
        shape=(20, 64, 64),
        voxel_um=VOX,
        labelling="ring",
        shell_thickness_um=0.2,
        noise=False,
        background_photons=0.0,
    )
    mid = img[10, 30, 20:41]  # line through the centre along x
    assert mid[10] < 0.3 * mid.max()  # centre dark
    # shell peak at the shell's mid radius, x = 6 - 0.64 um (+- one 0.2 um pixel)
    assert 4.0 + 0.2 * np.argmax(mid[:10]) == pytest.approx(6 - 0.64, abs=0.2)


def test_noise_is_poisson_and_seeded():
    kw = dict(shape=(4, 32, 32), voxel_um=VOX, background_photons=50.0)
    a = m.render_stack([], seed=7, **kw)
    b = m.render_stack([], seed=7, **kw)
    c = m.render_stack([], seed=8, **kw)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # Poisson: variance = mean = 50 (4096 voxels: the sample variance has ~2.2 % std error)
    assert a.mean() == pytest.approx(50, rel=0.02)
    assert a.var() == pytest.approx(50, rel=0.1)


def test_saturation_clips_to_dtype():
    img = m.render_stack(
        [np.array([[3.0, 3.0, 2.5]])],
        shape=(10, 32, 32),
        voxel_um=VOX,
        signal_photons=1000.0,
        dtype=np.uint8,
    )
    assert img.dtype == np.uint8
    assert img.max() == 255


def test_apparent_z_factor_stretches_the_object():
    kw = dict(shape=(60, 48, 48), voxel_um=(0.1, 0.2, 0.2), noise=False, background_photons=0.0)
    a = m.render_stack([np.array([[4.8, 4.8, 2.0]])], **kw)
    b = m.render_stack([np.array([[4.8, 4.8, 2.0]])], apparent_z_factor=1.5, **kw)
    za = (a.sum(axis=(1, 2)) * np.arange(60)).sum() / a.sum() * 0.1
    zb = (b.sum(axis=(1, 2)) * np.arange(60)).sum() / b.sum() * 0.1
    assert za == pytest.approx(2.0, abs=5e-3)
    assert zb == pytest.approx(3.0, abs=5e-3)  # centre moves to z * 1.5


def test_time_series_shape_and_bad_arguments():
    ts = m.render_time_series(
        [[m.straight_chain(3, center_um=(3, 3, 1))]] * 2, shape=(4, 32, 32), voxel_um=VOX
    )
    assert ts.shape == (2, 4, 32, 32)
    assert not np.array_equal(ts[0], ts[1])  # a different noise seed per frame
    with pytest.raises(InputError, match="labelling"):
        m.render_stack([], shape=(2, 8, 8), voxel_um=VOX, labelling="dots")
    with pytest.raises(InputError, match="voxel"):
        m.render_stack([], shape=(2, 8, 8), voxel_um=(0.5, 0, 0.2))
    with pytest.raises(InputError, match="bend radius"):
        m.hairpin_chain(6, bend_radius_um=0.3, center_um=(0, 0, 0))


def test_random_chain_field_keeps_chains_apart():
    chains = m.random_chain_field(8, box_um=(60, 60, 10), seed=3)
    assert len(chains) == 8
    for a in range(len(chains)):
        for b in range(a + 1, len(chains)):
            dmin = np.min(
                np.linalg.norm(chains[a].beads_um[:, None] - chains[b].beads_um[None], axis=2)
            )
            assert dmin >= 1.48 + 3.0 - 1e-9
