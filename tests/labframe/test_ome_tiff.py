"""OME-TIFF written by labframe.tiff.write_ome_tiff and microrheo.synthetic.write_tiff.

Each file is read back twice: by tifffile's OME parser (``TiffFile.ome_metadata`` parsed as XML,
independently of our reader) and by :func:`microrheo.io.open_frames` / ``read_stack``. The
calibration is written as decimal text (Python's shortest repr of the float), so it comes back
exactly: the tolerances are float round-off (1e-12 relative), not a measurement error.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest
import tifffile

from labframe.errors import InputError
from labframe.tiff import write_ome_tiff
from microrheo.io import open_frames, read_stack
from microrheo.synthetic import write_tiff

PX_UM, DZ_UM, DT_S = 0.1375, 0.42, 0.0125


def _pixels(path):
    """The OME ``Pixels`` attributes and the series axes, read by tifffile's OME parser."""
    with tifffile.TiffFile(path) as tif:
        assert tif.is_ome
        root = ET.fromstring(tif.ome_metadata)
        axes, shape = tif.series[0].axes, tif.series[0].shape
        data = tif.series[0].asarray()
    ns = {"ome": root.tag[1:].split("}")[0]}
    (pix,) = root.findall("ome:Image/ome:Pixels", ns)
    return pix.attrib, axes, shape, data


def _movie(shape, seed=0):
    return np.random.default_rng(seed).integers(0, 4000, shape, dtype=np.uint16)


def test_time_series_round_trip_through_the_ome_parser_and_open_frames(tmp_path):
    movie = _movie((5, 24, 32))
    p = write_ome_tiff(tmp_path / "m.ome.tif", movie, axes="TYX", pixel_size_um=PX_UM,
                       frame_interval_s=DT_S)  # fmt: skip
    a, axes, shape, data = _pixels(p)
    assert (axes, shape) == ("TYX", (5, 24, 32))
    np.testing.assert_array_equal(data, movie)
    assert float(a["PhysicalSizeX"]) == pytest.approx(PX_UM, rel=1e-12)
    assert float(a["PhysicalSizeY"]) == pytest.approx(PX_UM, rel=1e-12)
    assert a["PhysicalSizeXUnit"] == a["PhysicalSizeYUnit"] == "µm"
    assert float(a["TimeIncrement"]) == pytest.approx(DT_S, rel=1e-12)
    assert a["TimeIncrementUnit"] == "s"
    assert "PhysicalSizeZ" not in a
    with open_frames(p) as fr:
        assert len(fr) == 5
        assert fr.pixel_size_um == pytest.approx(PX_UM, rel=1e-12)
        assert fr.frame_interval_s == pytest.approx(DT_S, rel=1e-12)
        assert fr.calibration_origin["frame_interval_s"] == "OME TimeIncrement"
        assert fr.calibration_origin["pixel_size_um"] == "OME PhysicalSizeX/Y"
        np.testing.assert_array_equal(fr.raw(3), movie[3])


def test_tzyx_stack_series_round_trip(tmp_path):
    stacks = _movie((3, 4, 16, 20), seed=1)
    p = write_ome_tiff(tmp_path / "s.ome.tif", stacks, axes="TZYX", pixel_size_um=PX_UM,
                       z_step_um=DZ_UM, frame_interval_s=DT_S, compression="zlib")  # fmt: skip
    a, axes, shape, data = _pixels(p)
    assert (axes, shape) == ("TZYX", stacks.shape)
    np.testing.assert_array_equal(data, stacks)
    assert float(a["PhysicalSizeZ"]) == pytest.approx(DZ_UM, rel=1e-12)
    assert a["PhysicalSizeZUnit"] == "µm"
    assert (a["SizeT"], a["SizeZ"]) == ("3", "4")
    with open_frames(p) as fr:
        assert len(fr) == 3
        assert fr.frame_shape == (4, 16, 20)
        assert fr.voxel_size_um == pytest.approx((DZ_UM, PX_UM, PX_UM), rel=1e-12)
        assert fr.frame_interval_s == pytest.approx(DT_S, rel=1e-12)
        np.testing.assert_array_equal(fr.raw(2), stacks[2])


def test_a_single_z_stack_reads_as_a_stack_with_its_voxel(tmp_path):
    vol = _movie((6, 16, 16), seed=2)
    p = write_ome_tiff(tmp_path / "z.ome.tif", vol, axes="ZYX", pixel_size_um=PX_UM,
                       z_step_um=DZ_UM)  # fmt: skip
    a, axes, _, _ = _pixels(p)
    assert axes == "ZYX"
    assert "TimeIncrement" not in a
    st = read_stack(p)
    assert tuple(st.voxel_um) == pytest.approx((DZ_UM, PX_UM, PX_UM), rel=1e-12)
    np.testing.assert_array_equal(st.data, vol)


@pytest.mark.parametrize(("name", "ome", "is_ome"), [("v.ome.tif", None, True), ("v.tif", True, True),
                                                     ("v.tif", None, False)])  # fmt: skip
def test_synthetic_writer_writes_ome_or_imagej_with_the_same_calibration(
    tmp_path, name, ome, is_ome
):
    movie = _movie((4, 16, 16), seed=3)
    p = write_tiff(tmp_path / name, movie, pixel_size_um=PX_UM, frame_interval_s=DT_S, ome=ome)
    with tifffile.TiffFile(p) as tif:
        assert tif.is_ome == is_ome
        assert tif.is_imagej == (not is_ome)
    with open_frames(p) as fr:
        assert fr.pixel_size_um == pytest.approx(PX_UM, rel=1e-6)  # ImageJ: 1/px as a rational
        assert fr.frame_interval_s == pytest.approx(DT_S, rel=1e-12)
        origin = fr.calibration_origin["frame_interval_s"]
        assert origin == ("OME TimeIncrement" if is_ome else "ImageJ finterval")


def test_synthetic_writer_tzyx_ome_and_imagej(tmp_path):
    stacks = _movie((2, 3, 16, 16), seed=4)
    for name in ("s.ome.tif", "s.tif"):
        p = write_tiff(tmp_path / name, stacks, pixel_size_um=PX_UM, frame_interval_s=DT_S,
                       z_step_um=DZ_UM)  # fmt: skip
        with open_frames(p) as fr:
            assert fr.voxel_size_um == pytest.approx((DZ_UM, PX_UM, PX_UM), rel=1e-6), name
            assert fr.frame_interval_s == pytest.approx(DT_S, rel=1e-12), name
    with pytest.raises(InputError, match="z_step_um"):
        write_tiff(tmp_path / "bad.ome.tif", stacks, pixel_size_um=PX_UM, frame_interval_s=DT_S)


def test_bad_axes_or_missing_calibration_are_refused_and_nothing_is_left(tmp_path):
    movie = _movie((3, 8, 8))
    with pytest.raises(InputError, match="axes"):
        write_ome_tiff(tmp_path / "a.ome.tif", movie, axes="YX", pixel_size_um=PX_UM)
    with pytest.raises(InputError, match="frame_interval_s"):
        write_ome_tiff(tmp_path / "a.ome.tif", movie, axes="TYX", pixel_size_um=PX_UM)
    with pytest.raises(InputError, match="z_step_um"):
        write_ome_tiff(tmp_path / "a.ome.tif", movie, axes="ZYX", pixel_size_um=PX_UM)
    with pytest.raises(InputError, match="pixel_size_um"):
        # 5 mm: no microscope pixel (the range ends at 1 mm)
        write_ome_tiff(tmp_path / "a.ome.tif", movie, axes="TYX", pixel_size_um=5000.0,
                       frame_interval_s=DT_S)  # fmt: skip
    assert list(tmp_path.iterdir()) == []
