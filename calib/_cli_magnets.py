"""``calib magnets`` (the computed field of a magnet arrangement) and ``calib magnet-array``
(write the SI's arrangements as files); thin layers over :mod:`calib.steps`,
:mod:`calib.magnets` and :mod:`calib.magnet_arrays`."""

from __future__ import annotations

import argparse

from calib import magnet_arrays as ma
from calib import steps
from calib._cli import _print_result
from labframe.errors import InputError

__all__ = ["register"]


def _cmd_magnets(a) -> int:
    res = steps.run_magnets(
        a.arrangement,
        a.output,
        region_mm=a.region_mm,
        line_mm=None if a.line_mm is None else (a.line_mm[0], a.line_mm[1], int(a.line_mm[2])),
        plane_mm=None if a.plane_mm is None else (*a.plane_mm[:4], int(a.plane_mm[4])),
        compare=a.compare,
        fit=tuple(a.fit or ()),
        separation_range_mm=None
        if a.separation_range_mm is None
        else (a.separation_range_mm[0], a.separation_range_mm[1], int(a.separation_range_mm[2])),
        field_for_mT=tuple(a.field_for_mT or ()),
    )
    rc = _print_result(res)
    for row in res["details"].get("separation_for_field") or []:
        print(f"B = {row['field_mT']:g} mT at separation {row['separation_mm']:.4f} mm")
    cmp = res["details"].get("comparison")
    if cmp:
        print(f"comparison residual rms {cmp['residual_rms_mT']:.3g} mT ({cmp['n_points']} points)")
    return rc


def _cmd_array(a) -> int:
    if a.kind == "halbach-ring":
        if a.radius_mm is None or a.k is None:
            raise InputError(
                "a Halbach ring needs --radius-mm and --k", key="radius_mm", expected="both"
            )
        arr = ma.halbach_ring(
            a.radius_mm,
            a.k,
            tuple(a.dimensions_mm or ma.SI_OUTER_MAGNET_MM),
            remanence_T=a.remanence_T,
            orientation=a.orientation,
        )
    elif a.kind == "four-magnet":
        if a.separation_mm is None:
            raise InputError(
                "the four-magnet array needs --separation-mm", key="separation_mm", expected="mm"
            )
        arr = ma.four_magnet_array(
            a.separation_mm,
            dimensions_mm=tuple(a.dimensions_mm or ma.SI_OUTER_MAGNET_MM),
            remanence_T=a.remanence_T,
        )
    else:
        arr = ma.halbach32_reconstruction(remanence_T=a.remanence_T)
    ma.save_arrangement(arr, a.output)
    print(f"wrote {a.output}: {arr.name} ({len(arr.magnets)} magnets)")
    return 0


def register(subparsers) -> None:
    fmt = argparse.ArgumentDefaultsHelpFormatter
    p = subparsers.add_parser(
        "magnets",
        formatter_class=fmt,
        help="computed field of a permanent-magnet arrangement (centre field, homogeneity, "
        "gradient, maps; comparison with a measured scan)",
        description="ARRANGEMENT: JSON with magnets (cuboids: dimensions_mm; cylinders: "
        "diameter_mm, height_mm, axis; position_mm, magnetization_direction, remanence_T), "
        "lengths in mm, the sample plane z = 0 through the array centre (schema: "
        "calib/schemas/magnet_arrangement.schema.json; examples: calib/examples/).",
    )
    p.add_argument("arrangement", help="arrangement JSON file")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--region-mm",
        type=float,
        default=None,
        help="side of the central square for the homogeneity, mm (default 1.414: the SI's 2 mm^2)",
    )
    p.add_argument(
        "--line-mm",
        type=float,
        nargs=3,
        metavar=("X0", "X1", "N"),
        help="line along x through the centre: from X0 to X1 mm, N points (default: the array)",
    )
    p.add_argument(
        "--plane-mm",
        type=float,
        nargs=5,
        metavar=("X0", "X1", "Y0", "Y1", "N"),
        help="map of the plane z = 0, N x N points (default: the array's extent, 61 x 61)",
    )
    p.add_argument(
        "--compare",
        metavar="SCAN",
        help="measured scan: x_mm, B_mT (|B| along x) or separation_mm, B_mT (four-magnet)",
    )
    p.add_argument(
        "--fit",
        nargs="+",
        choices=["offset", "scale"],
        help="fit an alignment offset (mm) and/or a remanence scale to the measured scan",
    )
    p.add_argument(
        "--separation-range-mm",
        type=float,
        nargs=3,
        metavar=("S0", "S1", "N"),
        help="four-magnet array: centre field for N separations S0-S1 mm (default 20 200 46)",
    )
    p.add_argument(
        "--field-for-mT",
        type=float,
        nargs="+",
        metavar="B",
        help="four-magnet array: the separation(s) that give these centre fields, mT",
    )
    p.set_defaults(func=_cmd_magnets)

    p = subparsers.add_parser(
        "magnet-array",
        formatter_class=fmt,
        help="write an arrangement file: k-magnet Halbach ring, four-magnet array, or the "
        "32-magnet reconstruction",
    )
    p.add_argument("kind", choices=["halbach-ring", "four-magnet", "halbach32-reconstruction"])
    p.add_argument("-o", "--output", required=True, metavar="FILE", help="arrangement JSON")
    p.add_argument("--radius-mm", type=float, help="ring: radius of the magnet centres, mm")
    p.add_argument("--k", type=int, help="ring: number of magnets")
    p.add_argument(
        "--dimensions-mm",
        type=float,
        nargs=3,
        metavar=("A", "B", "C"),
        help="magnet edges, mm (default the SI's 14 14 15)",
    )
    p.add_argument(
        "--separation-mm", type=float, help="four-magnet: gap between opposite magnets, mm"
    )
    p.add_argument("--remanence-T", type=float, default=1.32, help="remanence Br, T")
    p.add_argument(
        "--orientation",
        choices=["magnetization", "radial"],
        default="magnetization",
        help="ring: cuboid body x along M (turned by 2 theta) or radial",
    )
    p.set_defaults(func=_cmd_array)
