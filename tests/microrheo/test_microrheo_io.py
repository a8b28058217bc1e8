"""Input layer: metadata, axes, channels, natural order, lazy reading, bad files, feature CSVs."""

from __future__ import annotations

import logging
import pickle
import tracemalloc

import numpy as np
import pandas as pd
import pytest
import tifffile
from PIL import Image

from labframe import columns as C
from labframe.errors import InputError
from microrheo.io import open_frames, read_features_csv, read_stack


def _frames(n=4, shape=(16, 20), seed=0, dtype=np.uint16):
    return np.random.default_rng(seed).integers(0, 1000, (n, *shape)).astype(dtype)


# --------------------------------------------------------------------------- metadata


def test_ome_tiff_calibration_with_units(tmp_path):
    data = _frames()
    path = tmp_path / "a.ome.tif"
    tifffile.imwrite(
        path,
        data,
        ome=True,
        metadata={
            "axes": "TYX",
            "PhysicalSizeX": 250,
            "PhysicalSizeXUnit": "nm",
            "PhysicalSizeY": 250,
            "PhysicalSizeYUnit": "nm",
            "TimeIncrement": 40,
            "TimeIncrementUnit": "ms",
        },
    )
    seq = open_frames(path)
    assert seq.pixel_size_um == pytest.approx(0.25)
    assert seq.frame_interval_s == pytest.approx(0.04)
    assert seq.ndim_spatial == 2
    assert seq.voxel_size_um is None
    assert len(seq) == 4
    assert seq.frame_shape == (16, 20)
    np.testing.assert_array_equal(seq.raw(3), data[3])
    assert seq[3].dtype == np.float64
    assert seq.calibration_origin["frame_interval_s"] == ("OME TimeIncrement")


def test_imagej_hyperstack_4d(tmp_path):
    data = _frames(3, (5, 16, 20))
    path = tmp_path / "ij.tif"
    tifffile.imwrite(
        path,
        data,
        imagej=True,
        resolution=(1 / 0.3, 1 / 0.3),
        metadata={"axes": "TZYX", "spacing": 0.8, "unit": "um", "finterval": 0.5},
    )
    seq = open_frames(path)
    assert seq.ndim_spatial == 3
    assert seq.frame_shape == (5, 16, 20)
    assert seq.voxel_size_um == pytest.approx((0.8, 0.3, 0.3))
    assert seq.frame_interval_s == pytest.approx(0.5)
    for t in range(3):
        np.testing.assert_array_equal(seq.raw(t), data[t])
    # explicit arguments win over the metadata, and say so
    seq2 = open_frames(path, pixel_size_um=0.31, z_step_um=1.0)
    assert seq2.voxel_size_um == pytest.approx((1.0, 0.31, 0.31))
    assert any("overrides the metadata" in n for n in seq2.notes)


def test_ome_multichannel_4d_needs_channel(tmp_path):
    data = np.random.default_rng(5).integers(0, 1000, (3, 2, 4, 16, 20)).astype(np.uint16)
    path = tmp_path / "tczyx.ome.tif"
    meta = {
        "axes": "TCZYX",
        "PhysicalSizeX": 0.2,
        "PhysicalSizeY": 0.2,
        "PhysicalSizeZ": 0.6,
        "TimeIncrement": 2,
        "TimeIncrementUnit": "min",
    }
    tifffile.imwrite(path, data, ome=True, compression="zlib", metadata=meta)
    with pytest.raises(InputError, match="channel"):
        open_frames(path)
    seq = open_frames(path, channel=1)
    assert seq.voxel_size_um == pytest.approx((0.6, 0.2, 0.2))
    assert seq.frame_interval_s == pytest.approx(120.0)
    np.testing.assert_array_equal(seq.raw(2), data[2, 1])


def test_imagej_slices_stack_is_read_as_time_series(tmp_path):
    # ImageJ saves a plain time-lapse as "slices" (axes ZYX): open_frames reads it as frames
    data = _frames(7)
    path = tmp_path / "slices.tif"
    tifffile.imwrite(path, data, imagej=True, metadata={"axes": "ZYX"})
    seq = open_frames(path, pixel_size_um=0.2, frame_interval_s=0.1)
    assert len(seq) == 7
    assert seq.ndim_spatial == 2
    np.testing.assert_array_equal(seq.raw(6), data[6])
    assert read_stack(path, voxel_um=(0.5, 0.2, 0.2)).axes == "ZYX"


def test_resolution_tag_tiff(tmp_path):
    path = tmp_path / "res.tif"
    tifffile.imwrite(
        path,
        _frames(),
        photometric="minisblack",
        resolution=(1e4 / 0.125, 1e4 / 0.125),
        resolutionunit="CENTIMETER",
    )
    seq = open_frames(path, frame_interval_s=0.1)
    assert seq.pixel_size_um == pytest.approx(0.125)
    assert seq.calibration_origin == {
        "pixel_size_um": "TIFF X/YResolution",
        "frame_interval_s": "argument",
    }


def test_display_resolution_is_not_a_calibration(tmp_path):
    path = tmp_path / "dpi.tif"
    tifffile.imwrite(
        path, _frames(), photometric="minisblack", resolution=(72, 72), resolutionunit="INCH"
    )
    with pytest.raises(InputError, match="pixel_size_um.*missing calibration"):
        open_frames(path, frame_interval_s=0.1)
    seq = open_frames(path, frame_interval_s=0.1, pixel_size_um=0.2)
    assert seq.pixel_size_um == 0.2


def test_missing_and_unphysical_calibration(tmp_path):
    path = tmp_path / "plain.tif"
    tifffile.imwrite(path, _frames(), photometric="minisblack")
    with pytest.raises(InputError, match="frame_interval_s"):
        open_frames(path, pixel_size_um=0.2)
    with pytest.raises(InputError, match="pixel_size_um.*physical range"):
        open_frames(path, pixel_size_um=0.0, frame_interval_s=0.1)
    with pytest.raises(InputError, match="frame_interval_s.*physical range"):
        open_frames(path, pixel_size_um=0.2, frame_interval_s=float("nan"))


def test_3d_needs_z_step(tmp_path):
    path = tmp_path / "v.tif"
    tifffile.imwrite(
        path, _frames(2, (3, 8, 8)), photometric="minisblack", metadata={"axes": "TZYX"}
    )
    with pytest.raises(InputError, match="z_step_um"):
        open_frames(path, pixel_size_um=0.2, frame_interval_s=1)
    assert open_frames(path, pixel_size_um=0.2, frame_interval_s=1, z_step_um=0.5).ndim_spatial == 3


# --------------------------------------------------------------------------- folders, channels


def test_folder_natural_order_and_rgba_channel(tmp_path):
    rng = np.random.default_rng(1)
    frames = {}
    for i in (10, 2, 1):  # written out of order; natural order is 1, 2, 10
        rgba = rng.integers(0, 255, (12, 14, 4)).astype(np.uint8)
        rgba[..., 3] = 255
        frames[i] = rgba
        Image.fromarray(rgba, "RGBA").save(tmp_path / f"frame_{i}.png")
    with pytest.raises(InputError, match="channel"):
        open_frames(tmp_path, pixel_size_um=0.1, frame_interval_s=0.1)
    seq = open_frames(tmp_path, channel=1, pixel_size_um=0.1, frame_interval_s=0.1)
    assert len(seq) == 3
    assert seq.frame_shape == (12, 14)
    for k, i in enumerate((1, 2, 10)):
        np.testing.assert_array_equal(seq.raw(k), frames[i][..., 1])
    with pytest.raises(InputError, match="channel 4 does not exist"):
        open_frames(tmp_path, channel=4, pixel_size_um=0.1, frame_interval_s=0.1)


def test_grey_stored_as_rgb_needs_no_channel(tmp_path):
    g = np.random.default_rng(2).integers(0, 255, (10, 10)).astype(np.uint8)
    for i in range(2):
        Image.fromarray(np.dstack([g, g, g]), "RGB").save(tmp_path / f"f{i}.png")
    seq = open_frames(tmp_path, pixel_size_um=0.1, frame_interval_s=0.1)
    assert seq.channel == 0
    np.testing.assert_array_equal(seq.raw(1), g)


def test_folder_of_tiff_zstacks_is_3d(tmp_path):
    data = _frames(3, (4, 8, 9))
    for t in range(3):
        tifffile.imwrite(tmp_path / f"t{t}.tif", data[t], photometric="minisblack")
    seq = open_frames(tmp_path, pixel_size_um=0.2, frame_interval_s=2.0, z_step_um=0.5)
    assert seq.ndim_spatial == 3
    assert seq.frame_shape == (4, 8, 9)
    np.testing.assert_array_equal(seq.raw(2), data[2])


def test_rgb_tiff_stack_and_compressed_pages(tmp_path):
    rgb = np.random.default_rng(3).integers(0, 255, (5, 16, 20, 3)).astype(np.uint8)
    for comp in (None, "zlib"):
        path = tmp_path / f"rgb_{comp}.tif"
        tifffile.imwrite(path, rgb, photometric="rgb", compression=comp)
        seq = open_frames(path, channel=2, pixel_size_um=0.2, frame_interval_s=0.5)
        assert len(seq) == 5
        np.testing.assert_array_equal(seq.raw(4), rgb[4, ..., 2])


def test_slicing_and_pickling_keep_lazy_access(tmp_path):
    data = _frames(6)
    path = tmp_path / "s.tif"
    tifffile.imwrite(path, data, photometric="minisblack", compression="zlib")
    seq = open_frames(path, pixel_size_um=0.2, frame_interval_s=0.5)
    sub = seq[2:5]
    assert len(sub) == 3
    np.testing.assert_array_equal(sub.raw(0), data[2])
    np.testing.assert_array_equal(sub.raw(-1), data[4])
    seq.raw(0)  # opens the file handle; pickling (for worker processes) must not carry it
    clone = pickle.loads(pickle.dumps(sub))
    np.testing.assert_array_equal(clone.raw(1), data[3])
    with pytest.raises(IndexError):
        sub.raw(3)


# --------------------------------------------------------------------------- lazy reading


@pytest.mark.parametrize("compression", [None, "zlib"])
def test_reading_one_frame_does_not_load_the_stack(tmp_path, compression):
    n, shape = 160, (512, 512)  # 80 MiB of uint16
    path = tmp_path / "big.tif"
    frame = np.random.default_rng(4).integers(0, 4000, shape).astype(np.uint16)
    with tifffile.TiffWriter(path) as tw:
        for i in range(n):
            tw.write(
                frame + i,
                photometric="minisblack",
                compression=compression,
                compressionargs={"level": 1} if compression else None,
                contiguous=compression is None,
            )
    total = n * frame.nbytes
    seq = open_frames(path, pixel_size_um=0.2, frame_interval_s=0.1)
    assert len(seq) == n
    tracemalloc.start()
    try:
        got = seq.raw(n - 7)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    np.testing.assert_array_equal(got, frame + (n - 7))
    # one frame is 0.5 MiB = 1/160 of the stack; allow a few frames of working memory
    assert peak < 0.05 * total, (peak, total)


# --------------------------------------------------------------------------- bad files


def test_truncated_tiff(tmp_path):
    good = tmp_path / "g.tif"
    tifffile.imwrite(good, _frames(8, (64, 64)), photometric="minisblack")
    bad = tmp_path / "t.tif"
    bad.write_bytes(good.read_bytes()[: good.stat().st_size - 3000])
    with pytest.raises(InputError, match=r"t\.tif.*truncated"):
        open_frames(bad, pixel_size_um=0.2, frame_interval_s=0.1)
    garbage = tmp_path / "x.tif"
    garbage.write_bytes(b"not a tiff at all")
    with pytest.raises(InputError, match="not a readable TIFF"):
        open_frames(garbage, pixel_size_um=0.2, frame_interval_s=0.1)


def test_mixed_frame_shapes(tmp_path):
    Image.fromarray(np.zeros((10, 10), np.uint8)).save(tmp_path / "a_1.png")
    Image.fromarray(np.zeros((10, 12), np.uint8)).save(tmp_path / "a_2.png")
    with pytest.raises(InputError, match=r"a_2\.png.*frame shape"):
        open_frames(tmp_path, pixel_size_um=0.1, frame_interval_s=0.1)


def test_missing_and_empty_inputs(tmp_path):
    with pytest.raises(InputError, match="not found"):
        open_frames(tmp_path / "none.tif")
    with pytest.raises(InputError, match="no PNG or TIFF frames"):
        open_frames(tmp_path)


# --------------------------------------------------------------------------- read_stack


def test_read_stack_axes_and_voxel(tmp_path):
    z = _frames(5, (8, 9))  # a z-stack
    path = tmp_path / "z.tif"
    tifffile.imwrite(
        path,
        z,
        imagej=True,
        resolution=(10, 10),
        metadata={"axes": "ZYX", "spacing": 0.4, "unit": "um"},
    )
    st = read_stack(path)
    assert st.axes == "ZYX"
    assert st.data.shape == (5, 8, 9)
    assert st.voxel_um == pytest.approx((0.4, 0.1, 0.1))
    assert st.frame_interval_s is None
    st2 = read_stack(path, voxel_um=(None, 0.05, 0.05))
    assert st2.voxel_um == pytest.approx((0.4, 0.05, 0.05))
    png = tmp_path / "p.png"
    Image.fromarray(z[0].astype(np.uint8)).save(png)
    with pytest.raises(InputError, match="pixel_size_um"):
        read_stack(png)
    st3 = read_stack(png, voxel_um=0.2)
    assert st3.axes == "YX"
    assert st3.voxel_um == (None, 0.2, 0.2)
    t4 = tmp_path / "t4.tif"
    tifffile.imwrite(
        t4,
        _frames(2, (3, 8, 9)),
        imagej=True,
        resolution=(5, 5),
        metadata={"axes": "TZYX", "spacing": 1.0, "unit": "um", "finterval": 3},
    )
    st4 = read_stack(t4)
    assert st4.axes == "TZYX"
    assert st4.data.shape == (2, 3, 8, 9)
    assert st4.frame_interval_s == 3


# --------------------------------------------------------------------------- features CSV


def test_features_csv_reading(tmp_path):
    df = pd.DataFrame(
        {
            "y": [1.0, 2.0],
            "x": [3.0, 4.0],
            "mass": [10.0, 11.0],
            "frame": [0, 1],
            "particle": [5, 5],
        }
    )
    df.to_csv(tmp_path / "f.csv")  # with trackpy's index column
    out = read_features_csv(tmp_path / "f.csv")
    assert list(out.columns) == [C.FRAME, C.X_PX, C.Y_PX, C.MASS]
    assert out[C.FRAME].dtype == np.int64


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("x,y,frame\n1,2,0\n,3,1\n", "'x'"),
        ("x,y,frame\n1,2,0\n1,inf,1\n", "'y'"),
        ("x,y,frame\n1,2,zero\n", "'frame'"),
        ("x,y,frame\n1,2,0.5\n", "'frame'"),
        ("x,frame\n1,0\n", "'y'"),
    ],
)
def test_features_csv_bad_values(tmp_path, text, field):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=field) as exc:
        read_features_csv(path)
    assert "bad.csv" in str(exc.value)
    assert "\n" not in str(exc.value)


# --------------------------------------------------------------------------- follow-up defects


def _cut(full, frac, tmp_path):
    raw = full.read_bytes()
    cut = tmp_path / f"cut_{full.name}"
    cut.write_bytes(raw[: int(len(raw) * frac)])
    return cut


def _complete_pages(path):
    # oracle: pages tifffile finds in the cut file whose pixel data lie wholly inside it
    size = path.stat().st_size
    with tifffile.TiffFile(path) as tif:
        return sum(
            max(o + c for o, c in zip(p.dataoffsets, p.databytecounts, strict=True)) <= size
            for p in tif.pages
        )


@pytest.mark.parametrize(
    ("kind", "kw"),
    [
        ("ome", {"ome": True, "metadata": {"axes": "TYX", "PhysicalSizeX": 0.2}}),
        ("imagej", {"imagej": True, "metadata": {"axes": "TYX"}}),
        ("shaped", {"photometric": "minisblack"}),
    ],
)
def test_truncated_multipage_tiff_is_refused_with_readable_page_count(tmp_path, kind, kw):
    full = tmp_path / f"{kind}.tif"
    tifffile.imwrite(full, _frames(10, (32, 32)), **kw)
    cut = _cut(full, 0.6, tmp_path)  # an interrupted copy: 60 % of the bytes
    n_ok = _complete_pages(cut)
    assert n_ok < 10
    pattern = rf"cut_{kind}\.tif.*truncated.*{n_ok} readable page"
    with pytest.raises(InputError, match=pattern):
        open_frames(cut, pixel_size_um=0.2, frame_interval_s=0.1)
    with pytest.raises(InputError, match=pattern):
        read_stack(cut, voxel_um=(0.5, 0.2, 0.2))
    # the complete file still reads
    assert len(open_frames(full, pixel_size_um=0.2, frame_interval_s=0.1)) == 10


def test_ome_zyx_stack_is_not_a_time_series(tmp_path):
    path = tmp_path / "z.ome.tif"
    meta = {"axes": "ZYX", "PhysicalSizeX": 0.2, "PhysicalSizeY": 0.2, "PhysicalSizeZ": 0.5}
    tifffile.imwrite(path, _frames(20, (16, 16)), ome=True, metadata=meta)
    with pytest.raises(InputError, match=r"z\.ome\.tif.*one z-stack \(axes ZYX\).*time series"):
        open_frames(path, frame_interval_s=0.1)
    # read_stack (chain shapes) still takes it as a z-stack
    assert read_stack(path).axes == "ZYX"
    # an OME time series of z-stacks is fine
    t_path = tmp_path / "tz.ome.tif"
    tifffile.imwrite(t_path, _frames(6, (3, 16, 16)), ome=True, metadata={**meta, "axes": "TZYX"})
    assert len(open_frames(t_path, frame_interval_s=0.1)) == 6


def test_pixel_size_given_in_nm_gets_a_hint_and_large_pixels_warn(tmp_path):
    from labframe.errors import PlausibilityWarning

    path = tmp_path / "a.tif"
    tifffile.imwrite(path, _frames(3), photometric="minisblack")
    with pytest.raises(InputError, match=r"pixel_size_um.*did you give nm\? 351 nm = 0\.351 um"):
        open_frames(path, pixel_size_um=351, frame_interval_s=0.1)
    with pytest.raises(InputError, match=r"did you give nm\? 351 nm = 0\.351 um"):
        read_stack(path, voxel_um=351)
    with pytest.warns(PlausibilityWarning, match=r"50 um per pixel.*optical microscopy"):
        seq = open_frames(path, pixel_size_um=50, frame_interval_s=0.1)
    assert any("50 um per pixel" in n for n in seq.notes)
    assert open_frames(path, pixel_size_um=0.35, frame_interval_s=0.1).notes == []


def test_channel_that_does_not_exist_is_refused(tmp_path):
    grey = tmp_path / "grey.tif"
    tifffile.imwrite(grey, _frames(3), photometric="minisblack")
    with pytest.raises(InputError, match=r"grey\.tif.*channel.*1 channel"):
        open_frames(grey, channel=5, pixel_size_um=0.2, frame_interval_s=0.1)
    with pytest.raises(InputError, match=r"grey\.tif.*channel.*1 channel"):
        read_stack(grey, channel=5, voxel_um=(0.5, 0.2, 0.2))
    # channel 0 of a grey image is the image itself
    seq = open_frames(grey, channel=0, pixel_size_um=0.2, frame_interval_s=0.1)
    np.testing.assert_array_equal(seq.raw(1), _frames(3)[1])
    rgb = tmp_path / "rgb.tif"
    tifffile.imwrite(rgb, _frames(2, (16, 20, 3), dtype=np.uint8), photometric="rgb")
    with pytest.raises(InputError, match=r"rgb\.tif.*channel.*3 channels"):
        open_frames(rgb, channel=3, pixel_size_um=0.2, frame_interval_s=0.1)
    folder = tmp_path / "pngs"
    folder.mkdir()
    for i in range(2):
        Image.fromarray(np.full((8, 8), i, np.uint8)).save(folder / f"f_{i}.png")
    with pytest.raises(InputError, match=r"channel.*1 channel"):
        open_frames(folder, channel=2, pixel_size_um=0.2, frame_interval_s=0.1)


def test_tiff_cut_in_its_trailing_ome_metadata_is_refused(tmp_path):
    # compressed OME: the pixel data of all 10 pages are whole, only the OME-XML at the end is
    # cut; tifffile would drop the tag (and the calibration) and read on
    full = tmp_path / "m.ome.tif"
    tifffile.imwrite(full, _frames(10, (32, 32)), ome=True, compression="zlib")
    raw = full.read_bytes()
    cut = tmp_path / "m_cut.ome.tif"
    cut.write_bytes(raw[: len(raw) - 20])
    assert _complete_pages(cut) == 10
    with pytest.raises(InputError, match=r"m_cut\.ome\.tif.*truncated.*10 readable page"):
        open_frames(cut, pixel_size_um=0.2, frame_interval_s=0.1)


# --------------------------------------------------------------------------- no process-wide state


def test_reading_tiffs_quiets_tifffile_only_while_reading(tmp_path, monkeypatch):
    import microrheo.io as mio

    path = tmp_path / "s.tif"
    data = _frames()
    tifffile.imwrite(path, data, photometric="minisblack")
    log = logging.getLogger("tifffile")
    old, handlers, propagate = log.level, list(log.handlers), log.propagate
    inside = []
    real = mio._is_split_series

    def spy(tif):  # runs while the file is parsed
        inside.append(log.level)
        return real(tif)

    monkeypatch.setattr(mio, "_is_split_series", spy)
    log.setLevel(logging.DEBUG)  # a user debugging their TIFFs
    try:
        seq = open_frames(path, pixel_size_um=0.1, frame_interval_s=0.1)
        np.testing.assert_array_equal(seq.raw(2), data[2])
        stack = read_stack(path, voxel_um=(1.0, 0.1, 0.1))
        assert stack.data.shape[-2:] == data.shape[-2:]
        assert inside
        assert set(inside) == {logging.ERROR}
        assert log.level == logging.DEBUG
        assert log.handlers == handlers
        assert log.propagate == propagate
    finally:
        log.setLevel(old)
