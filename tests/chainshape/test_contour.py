"""Chains in synthetic confocal stacks: accuracy of centre lines, lengths, counts, classes.

Every stack is rendered by chainshape.contour.microscopy with a confocal Gaussian PSF (lateral FWHM
0.25 um, axial 0.7 um), anisotropic voxels 0.5 x 0.2 x 0.2 um (z, y, x), 100 signal photons on
a 5-photon background and Poisson shot noise, 20 x 128 x 128 voxels, fixed seeds.
The truth is the generating centre line through the bead centres (2 nm samples).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy.spatial import cKDTree

from chainshape.contour import extract_chains
from chainshape.contour import microscopy as m
from labframe.errors import InputError, PlausibilityWarning

VOX = (0.5, 0.2, 0.2)
SHAPE = (20, 128, 128)
D = 1.48


def centerline_rms(res, truth, chain=0):
    """RMS distance of the extracted centre-line samples from the true centre line, um."""
    pts = res.contours.loc[res.contours.chain == chain, ["x_um", "y_um", "z_um"]].to_numpy()
    dist, _ = cKDTree(truth.curve_um).query(pts)
    return float(np.sqrt(np.mean(dist**2)))


CASES = {
    "straight": (m.straight_chain(10, center_um=(12.9, 12.7, 4.8), angle_deg=17), "straight"),
    "rotated": (m.rotated_chain(9, psi_deg=25, center_um=(12.7, 12.9, 5.1)), "rotated"),
    "buckled": (
        m.buckled_chain(
            14, wavelength_um=8, amplitude_um=0.8, center_um=(12.8, 12.8, 5.0), angle_deg=10
        ),
        "buckled",
    ),
    # a deep U (hairpin_chain with arms 2 R = 2.7 d apart): not folded onto itself, buckled
    "deep U": (
        m.hairpin_chain(14, bend_radius_um=2.0, center_um=(16.0, 12.8, 5.0), angle_deg=5),
        "buckled",
    ),
    "s-shape": (
        m.s_shaped_chain(
            11, slope=0.1, cubic_per_um2=1 / 50, center_um=(12.8, 12.8, 5.0), angle_deg=-20
        ),
        "s-shape",
    ),
}


@pytest.mark.parametrize("name", list(CASES))
def test_resolved_solid_beads(name):
    truth, cls = CASES[name]
    st = m.render_stack([truth], shape=SHAPE, voxel_um=VOX, seed=11)
    # the straight chain lies at 17 deg: a field perpendicular to it leaves it unrotated
    res = extract_chains(
        st, bead_diameter_um=D, voxel_um=VOX, field_direction=107 if name == "straight" else 90
    )
    assert len(res.chains) == 1, res.report()
    row = res.chains.iloc[0]
    # the acceptance limits: centre-line RMS <= 0.05 um, length within 2 %, count exact
    assert centerline_rms(res, truth) <= 0.05
    assert row.length_um == pytest.approx(truth.length_um, rel=0.02)
    assert row.n_beads == truth.n_beads
    assert row.n_beads_counted
    assert row.route == "hybrid"
    assert row.shape_class == cls
    assert not row.touches_border
    # bead centres: each found bead within 0.06 um of a true one (3D, z voxel 0.5 um)
    b = res.beads[["x_um", "y_um", "z_um"]].to_numpy()
    dist, _ = cKDTree(truth.beads_um).query(b)
    assert dist.max() < 0.06


def test_rotation_angle_and_sign():
    truth = m.rotated_chain(9, psi_deg=25, center_um=(12.7, 12.9, 5.1))
    st = m.render_stack([truth], shape=SHAPE, voxel_um=VOX, seed=2)
    res = extract_chains(st, bead_diameter_um=D, voxel_um=VOX, field_direction=90)
    # psi of a straight chain from bead-centre end points: ~0.03 um over 11.8 um -> 0.15 deg
    assert res.chains.psi_deg[0] == pytest.approx(25.0, abs=0.5)
    # field along -y with the undeformed axis kept along +x flips the frame y axis: psi
    # changes sign; with the field alone the frame turns by 180 deg and psi stays
    res2 = extract_chains(
        st, bead_diameter_um=D, voxel_um=VOX, field_direction=-90, undeformed_axis=0
    )
    assert res2.chains.psi_deg[0] == pytest.approx(-25.0, abs=0.5)
    res2 = extract_chains(st, bead_diameter_um=D, voxel_um=VOX, field_direction=-90)
    assert res2.chains.psi_deg[0] == pytest.approx(25.0, abs=0.5)
    # undeformed axis given at 25 deg: the chain is not rotated relative to it
    res3 = extract_chains(
        st, bead_diameter_um=D, voxel_um=VOX, undeformed_axis=25, field_direction=115
    )
    assert res3.chains.psi_deg[0] == pytest.approx(0.0, abs=0.5)
    assert res3.chains.shape_class[0] == "straight"


def test_buckled_wavelength_and_amplitude():
    truth = m.buckled_chain(16, wavelength_um=7.0, amplitude_um=0.9, center_um=(12.8, 12.8, 5.0))
    st = m.render_stack([truth], shape=SHAPE, voxel_um=VOX, seed=5)
    res = extract_chains(st, bead_diameter_um=D, voxel_um=VOX, field_direction=90)
    row = res.chains.iloc[0]
    # the wavelength is measured along s (arc length): lambda_s = lambda * mean(ds/dx)
    x = np.linspace(0, 7.0, 20001)
    dsdx = np.sqrt(1 + (0.9 * 2 * np.pi / 7.0 * np.cos(2 * np.pi * x / 7.0)) ** 2).mean()
    assert row.wavelength_um == pytest.approx(7.0 * dsdx, rel=0.03)  # 2.4 periods fitted
    assert row.amplitude_um == pytest.approx(0.9, rel=0.05)
    # naive reference for the deflection: largest distance of the true curve from its chord
    c = truth.curve_um
    e = (c[-1] - c[0]) / np.linalg.norm(c[-1] - c[0])
    rel = c - c[0]
    ref = np.max(np.linalg.norm(rel - np.outer(rel @ e, e), axis=1))
    assert row.max_deflection_um == pytest.approx(ref, abs=0.05)


@pytest.mark.parametrize(
    "truth",
    [
        m.straight_chain(10, center_um=(12.8, 12.9, 5.0), angle_deg=-12),
        m.buckled_chain(12, wavelength_um=10, amplitude_um=0.6, center_um=(12.8, 12.8, 5.0)),
    ],
    ids=["straight", "bent"],
)
def test_ring_labelled_beads_ridge_route(truth):
    st = m.render_stack(
        [truth], shape=SHAPE, voxel_um=VOX, seed=4, labelling="ring", shell_thickness_um=0.2
    )
    for route in ("ridge", "auto"):
        res = extract_chains(st, bead_diameter_um=D, voxel_um=VOX, route=route, field_direction=90)
        assert len(res.chains) == 1
        row = res.chains.iloc[0]
        assert row.route == "ridge"  # auto must not take the bright contacts for beads
        assert centerline_rms(res, truth) <= 0.05
        assert row.length_um == pytest.approx(truth.length_um, rel=0.02)
        assert row.n_beads == truth.n_beads
        assert not row.n_beads_counted


def test_ridge_route_on_solid_beads():
    truth, _ = CASES["rotated"]
    st = m.render_stack([truth], shape=SHAPE, voxel_um=VOX, seed=6)
    res = extract_chains(st, bead_diameter_um=D, voxel_um=VOX, route="ridge", field_direction=90)
    row = res.chains.iloc[0]
    assert row.route == "ridge"
    assert centerline_rms(res, truth) <= 0.05
    assert row.length_um == pytest.approx(truth.length_um, rel=0.02)


def test_bead_route_separates_touching_chains():
    # a T: the end bead of chain B touches the side of chain A
    a = m.straight_chain(9, center_um=(12.8, 8.0, 5.0), angle_deg=0)
    b_start = a.beads_um[4] + np.array([0.0, D, 0.0])
    b = np.array([b_start + np.array([0.0, k * D, 0.0]) for k in range(6)])
    st = m.render_stack([a, b], shape=SHAPE, voxel_um=VOX, seed=8)
    res = extract_chains(st, bead_diameter_um=D, voxel_um=VOX, field_direction=90)
    assert sorted(res.chains.n_beads) == [6, 9], res.report()
    assert all(res.chains.route == "beads")


def test_several_chains_debris_single_beads_and_border():
    chains = [
        m.straight_chain(6, center_um=(6, 3.5, 5), angle_deg=0),
        m.rotated_chain(6, psi_deg=20, center_um=(8, 10, 5)),
        m.s_shaped_chain(8, slope=0.05, cubic_per_um2=1 / 36, center_um=(9, 17.5, 5)),
        m.straight_chain(6, center_um=(22, 23, 5), angle_deg=90),  # runs out of the stack (y+)
    ]
    # a single bead, a small piece of debris and an aggregate (one big sphere)
    extra = [[21.0, 10.0, 5.0, D], [3.0, 24.0, 5.0, 0.8], [16.5, 5.5, 5.0, 3.2]]
    st = m.render_stack(
        chains, shape=SHAPE, voxel_um=VOX, seed=9, extra_beads=extra, signal_photons=150.0
    )
    res = extract_chains(st, bead_diameter_um=D, voxel_um=VOX, field_direction=90)
    assert len(res.chains) == 4, res.report()
    border = res.chains[res.chains.touches_border]
    assert len(border) == 1
    assert border.border_faces.iloc[0] == "y+"
    reasons = " | ".join(res.rejected.reason)
    assert "single bead" in reasons
    assert "debris" in reasons
    assert "aggregate" in reasons
    assert len(res.rejected) == 3
    # chain ids are 0..n-1 and the contour table holds each
    assert sorted(res.contours.chain.unique()) == sorted(res.chains.chain)
    assert any("border" in w for w in res.warnings)


def test_two_dimensional_image():
    truth = m.buckled_chain(10, wavelength_um=9, amplitude_um=0.7, center_um=(12.8, 12.8, 0.0))
    img = m.render_stack([truth], shape=(1, 128, 128), voxel_um=VOX, seed=3)[0]
    res = extract_chains(img, bead_diameter_um=D, voxel_um=(0.2, 0.2), field_direction=90)
    assert len(res.chains) == 1
    assert centerline_rms(res, truth) <= 0.05
    assert res.chains.n_beads[0] == 10
    assert np.all(res.contours.z_um == 0.0)


def test_time_series_keeps_chain_ids():
    frames = [
        [
            m.rotated_chain(7, psi_deg=p, center_um=(8, 8, 5)),
            m.buckled_chain(9, wavelength_um=8, amplitude_um=a, center_um=(14, 19, 5)),
        ]
        for p, a in [(0, 0.3), (10, 0.6), (20, 0.9)]
    ]
    ts = m.render_time_series(frames, shape=SHAPE, voxel_um=VOX, seed=1)
    res = extract_chains(
        ts, bead_diameter_um=D, voxel_um=VOX, field_direction=90, frame_interval_s=2.0
    )
    assert len(res.chains) == 6
    assert set(res.chains.frame) == {0, 1, 2}
    np.testing.assert_allclose(sorted(res.chains.t_s.unique()), [0.0, 2.0, 4.0])
    rot = res.chains[res.chains.center_y_um < 12].sort_values("frame")
    assert rot.chain.nunique() == 1  # the same id in every frame
    np.testing.assert_allclose(rot.psi_deg, [0, 10, 20], atol=0.6)
    buck = res.chains[res.chains.center_y_um > 12].sort_values("frame")
    assert buck.chain.nunique() == 1
    assert buck.chain.iloc[0] != rot.chain.iloc[0]
    assert np.all(np.diff(buck.max_deflection_um) > 0)  # the buckle grows


def test_bead_route_alone():
    truth, _ = CASES["deep U"]
    st = m.render_stack([truth], shape=SHAPE, voxel_um=VOX, seed=12)
    res = extract_chains(st, bead_diameter_um=D, voxel_um=VOX, route="beads", field_direction=90)
    row = res.chains.iloc[0]
    assert row.route == "beads"
    assert row.n_beads == truth.n_beads
    assert centerline_rms(res, truth) <= 0.05
    assert row.length_um == pytest.approx(truth.length_um, rel=0.02)


def test_hairpin_with_arms_1_2_d_apart_is_refused_as_touching():
    # a true hairpin (bend radius 0.6 d: arms 1.2 d = 1.78 um apart centre to centre, 0.3 um
    # between their surfaces, about the lateral PSF FWHM of 0.25 um): the two arms' images merge
    # into one branched object; the extractor cannot tell the arms apart and says so rather
    # than return a wrong chain (what it does with the arms apart: the deep U case above)
    truth = m.hairpin_chain(14, bend_radius_um=0.6 * D, center_um=(16.0, 12.8, 5.0), angle_deg=5)
    st = m.render_stack([truth], shape=SHAPE, voxel_um=VOX, seed=11)
    with pytest.raises(InputError, match="touching or crossing chains that could not be separated"):
        extract_chains(st, bead_diameter_um=D, voxel_um=VOX, field_direction=90)


def test_hairpin_with_arms_in_contact_is_refused_as_touching():
    truth = m.hairpin_chain(14, bend_radius_um=0.5 * D, center_um=(16.0, 12.8, 5.0), angle_deg=5)
    st = m.render_stack([truth], shape=SHAPE, voxel_um=VOX, seed=11)
    with pytest.raises(InputError, match="touching or crossing chains that could not be separated"):
        extract_chains(st, bead_diameter_um=D, voxel_um=VOX, field_direction=90)


def test_wrong_voxel_size_is_flagged():
    # the lateral pixel given 20 % too large: beads appear 1.2 d apart -> PlausibilityWarning
    # (and the count falls back to the ridge estimate, which is then wrong: hence the warning)
    truth = m.straight_chain(8, center_um=(12.8, 12.8, 5.0), angle_deg=30)
    st = m.render_stack([truth], shape=SHAPE, voxel_um=VOX, seed=13)
    with pytest.warns(PlausibilityWarning, match="regularly spaced bead maxima"):
        res = extract_chains(st, bead_diameter_um=D, voxel_um=(0.5, 0.24, 0.24), field_direction=90)
    assert any("voxel size" in w for w in res.warnings)
    assert res.chains.bead_spacing_um[0] == pytest.approx(1.2 * 1.48, rel=0.03)


def test_background_gradient_is_removed():
    from chainshape.contour.segment import estimate_background

    # oracle: a linear ramp is reproduced by the block medians + bilinear interpolation
    # between the block centres (exact there; constant extension beyond the outer centres)
    ramp = np.broadcast_to(3.0 + 0.5 * np.arange(128)[None, None, :], (4, 128, 128)).astype(
        np.float32
    )
    bg = estimate_background(ramp, voxel_um=VOX, block_um=6.0)
    inner = slice(19, 108)  # between the outer block centres (18.5, 108.5 px; 30 px blocks)
    np.testing.assert_allclose(bg[:, :, inner], ramp[:, :, inner], atol=0.3)  # median of even px
    # a chain on a background rising by 60 photons across the field (signal 100)
    truth, _ = CASES["buckled"]
    st = m.render_stack(
        [truth], shape=SHAPE, voxel_um=VOX, seed=14, background_gradient_per_um=60 / 25.6
    )
    res = extract_chains(st, bead_diameter_um=D, voxel_um=VOX, field_direction=90)
    assert len(res.chains) == 1
    assert centerline_rms(res, truth) <= 0.05
    assert res.chains.n_beads[0] == truth.n_beads


@pytest.mark.parametrize("engine", ["python", "numba"])
@pytest.mark.parametrize("dtype", [np.uint16, np.uint8, np.float32, np.float64])
def test_segment_projection_is_the_maximum_along_z(engine, dtype):
    """``segment(..., projection=True)``: the stack's own maximum along z, in its type (made
    in the fused first pass for uint8 / uint16 / float32 with the numba engine)."""
    from chainshape.contour.segment import segment

    if engine == "numba":
        pytest.importorskip("numba")
    ch = m.buckled_chain(10, center_um=(9.0, 8.0, 3.0), wavelength_um=12.0, amplitude_um=1.0)
    st = m.render_stack([ch], shape=(12, 81, 95), voxel_um=VOX, seed=5)  # odd rows
    st = np.minimum(st, 250).astype(dtype)
    seg = segment(st, voxel_um=VOX, bead_diameter_um=D, engine=engine, projection=True)
    np.testing.assert_array_equal(seg.projection, st.max(axis=0))
    assert seg.projection.dtype == st.dtype
    assert segment(st, voxel_um=VOX, bead_diameter_um=D, engine=engine).projection is None


def test_an_error_in_an_object_thread_reaches_the_caller(monkeypatch):
    """An exception raised in either thread of the objects' pool is raised by
    extract_chains (after both threads have stopped), and the kept pool still works."""
    import chainshape.contour.extract as ex

    pytest.importorskip("numba")
    chains = [
        m.straight_chain(7, center_um=(6.0, 6.0, 3.0), angle_deg=10),
        m.straight_chain(7, center_um=(15.0, 12.0, 3.0), angle_deg=50),
    ]
    st = m.render_stack(chains, shape=(12, 90, 110), voxel_um=VOX, seed=9)
    monkeypatch.setattr(ex, "_n_threads", lambda engine: 2)
    good = extract_chains(st, bead_diameter_um=D, voxel_um=VOX, field_direction=90)
    assert len(good.chains) == 2
    real = ex._centerlines_for_object
    calls = []

    def failing(crop, **kw):
        calls.append(1)
        if len(calls) == 2:  # the second object, in whichever thread takes it
            raise RuntimeError("boom in an object thread")
        return real(crop, **kw)

    monkeypatch.setattr(ex, "_centerlines_for_object", failing)
    with pytest.raises(RuntimeError, match="boom in an object thread"):
        extract_chains(st, bead_diameter_um=D, voxel_um=VOX, field_direction=90)
    monkeypatch.setattr(ex, "_centerlines_for_object", real)
    again = extract_chains(st, bead_diameter_um=D, voxel_um=VOX, field_direction=90)
    pd.testing.assert_frame_equal(again.chains, good.chains)


@pytest.mark.skipif(not hasattr(__import__("os"), "fork"), reason="needs os.fork")
def test_kept_pools_work_in_a_forked_child():
    """A child forked after the pools were made (multiprocessing's default start method on
    Linux) gets new ones: its passes finish instead of waiting for the parent's threads."""
    import os
    import signal
    import warnings

    numba = pytest.importorskip("numba")
    from chainshape.contour.segment import _in_threads

    if numba.get_num_threads() < 2:
        pytest.skip("one numba thread: no pool is used")
    seen = np.zeros(8, dtype=int)

    def kernel(out, lo, hi):
        out[lo:hi] += 1

    _in_threads(kernel, 8, seen)  # the parent's pool exists now
    with warnings.catch_warnings():  # Python >= 3.12 warns of fork() with threads running
        warnings.simplefilter("ignore", DeprecationWarning)
        pid = os.fork()
    if pid == 0:  # the child: exit 0 only if its passes complete
        code = 1
        try:
            signal.alarm(20)  # a child stuck on the parent's pool dies instead of hanging
            child = np.zeros(8, dtype=int)
            _in_threads(kernel, 8, child)
            code = 0 if (child == 1).all() else 2
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0


@pytest.mark.parametrize("threads", [1, 2])
def test_in_threads_covers_every_index_once(threads):
    """segment._in_threads cuts 0 .. n - 1 into contiguous ranges, each run once (the first
    in the calling thread), whatever numba's thread count."""
    numba = pytest.importorskip("numba")
    from chainshape.contour.segment import _in_background, _in_threads

    before = numba.get_num_threads()
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    try:
        for n in (0, 1, 2, 7):
            seen = np.zeros(n, dtype=int)

            def kernel(out, lo, hi):
                out[lo:hi] += 1

            _in_threads(kernel, n, seen)
            np.testing.assert_array_equal(seen, np.ones(n, dtype=int))
        assert _in_background(sum, [1, 2, 3]).result() == 6
    finally:
        numba.set_num_threads(before)


def test_objects_measured_in_threads_equal_the_serial_segmentation(monkeypatch):
    """The segmentation's per-object tests run with the objects' centre lines (in threads
    where there are several): the same chains, contours, beads and rejected objects with one
    thread or three, and the segmentation's own rejections those of segment()."""
    import chainshape.contour.extract as ex
    from chainshape.contour.segment import segment

    pytest.importorskip("numba")
    chains = [
        m.straight_chain(7, center_um=(6.0, 6.0, 3.0), angle_deg=10),
        m.buckled_chain(9, center_um=(14.0, 12.0, 3.0), wavelength_um=10.0, amplitude_um=0.8),
        m.straight_chain(1, center_um=(16.0, 4.0, 3.0)),  # a single bead: rejected
    ]
    st = m.render_stack(chains, shape=(12, 90, 110), voxel_um=VOX, seed=9)
    out = {}
    for n in (1, 3):
        monkeypatch.setattr(ex, "_n_threads", lambda engine, n=n: n)
        out[n] = extract_chains(st, bead_diameter_um=D, voxel_um=VOX, field_direction=90)
    one, three = out[1], out[3]
    # both kinds of object are exercised
    assert len(one.chains) == 2
    assert len(one.rejected) >= 1
    for name in ("chains", "contours", "beads", "rejected"):
        pd.testing.assert_frame_equal(getattr(one, name), getattr(three, name))
    np.testing.assert_array_equal(one.projections, three.projections)
    own = segment(st, voxel_um=VOX, bead_diameter_um=D).rejected
    assert len(own) >= 1
    pd.testing.assert_frame_equal(one.rejected.iloc[: len(own)], own)
