"""Generators of the SI's magnet arrangements and the four-magnet array's field-vs-separation curve.

* :func:`halbach_ring`: ``k`` cuboids on a circle, magnetised in the Halbach dipole pattern (the
  magnet at polar angle theta is magnetised at angle 2 theta, so the fields add up along +x at
  the centre);
* :func:`four_magnet_array`: the SI's adjustable array (Fig. S6): four 14 x 14 x 15 mm^3 magnets
  of 1.32 T, a k = 4 Halbach ring whose gap sets the centre field (0-101 mT in the SI);
* :func:`halbach32_reconstruction`: two concentric 16-magnet rings (8 x 8 x 15 and
  14 x 14 x 15 mm^3, as SI 2.4 lists) sized to give the SI's ~216 mT at the centre. The layout of
  the paper's Fig. 1a is not in our sources: this is a reconstruction, marked so in the file;
* :func:`center_field_vs_separation` and :func:`separation_for_field`: the curve of Fig. S6a and
  its inverse, computed from the magnets (no interpolation of a table).

Every generated :class:`~calib.magnets.MagnetArrangement` records its generator and parameters,
so that a file written with :func:`save_arrangement` can be regenerated (and a separation scan
compared with it).

References
----------
K. Halbach, "Design of permanent multipole magnets with oriented rare earth cobalt material",
Nucl. Instrum. Methods 169, 1-10 (1980), doi:10.1016/0029-554X(80)90094-4.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import optimize

from calib.magnets import Magnet, MagnetArrangement, arrangement_from_dict, check_arrangement
from labframe.errors import InputError
from labframe.records import atomic_write_json

__all__ = [
    "SI_REMANENCE_T",
    "center_field_vs_separation",
    "four_magnet_array",
    "generator_parameters",
    "halbach32_reconstruction",
    "halbach_ring",
    "ideal_halbach_field_T",
    "save_arrangement",
    "separation_for_field",
]

#: remanence of the SI's NdFeB magnets (AR.ON GmbH, manufacturer's value), T
SI_REMANENCE_T = 1.32
#: SI 2.4: inner- and outer-ring magnets of the 32-magnet array, and the four-magnet array's
SI_INNER_MAGNET_MM = (8.0, 8.0, 15.0)
SI_OUTER_MAGNET_MM = (14.0, 14.0, 15.0)
#: radii of the reconstructed 32-magnet array (chosen to give ~216 mT, see halbach32_reconstruction)
RECONSTRUCTION_RADII_MM = (25.5, 45.5)


def ideal_halbach_field_T(
    remanence_T: float, r_in_mm: float, r_out_mm: float, k: int | None = None
) -> float:
    """Bore field of an infinitely long Halbach dipole cylinder, T.

    ``B = Br ln(r_out / r_in)`` for the continuous magnetisation pattern; with ``k`` segments
    that are annular sectors, each uniformly magnetised along its mid-angle direction, the
    uniform (dipole) part is reduced by ``sin(2 pi / k) / (2 pi / k)`` (Halbach 1980). Exact at
    the centre in two dimensions; finite-length rings give less (ends, ~ (r / length)^2), and
    cuboids approximate the sectors only when they nearly fill the ring.
    """
    if not (0 < r_in_mm < r_out_mm):
        raise InputError(
            f"radii {r_in_mm}, {r_out_mm}", key="r_in_mm", expected="0 < r_in_mm < r_out_mm"
        )
    B = remanence_T * math.log(r_out_mm / r_in_mm)
    if k is not None:
        a = 2 * math.pi / k
        B *= math.sin(a) / a
    return B


def _ring_magnets(
    radius_mm, k, dimensions_mm, remanence_T, orientation, z_mm, label
) -> list[Magnet]:
    if orientation not in ("magnetization", "radial"):
        raise InputError(
            f"orientation {orientation!r}",
            key="orientation",
            expected="'magnetization' (body x along M) or 'radial' (body x radial)",
        )
    out = []
    for j in range(k):
        th = 2 * math.pi * j / k
        phi = 2 * th
        rot = phi if orientation == "magnetization" else th
        out.append(
            Magnet(
                "cuboid",
                (radius_mm * math.cos(th), radius_mm * math.sin(th), float(z_mm)),
                (math.cos(phi), math.sin(phi), 0.0),
                float(remanence_T),
                dimensions_mm=tuple(float(d) for d in dimensions_mm),
                rotation_axis=(0.0, 0.0, 1.0),
                rotation_angle_deg=math.degrees(rot) % 360,
                label=f"{label}{j}",
            )
        )
    return out


def _finish(magnets, name, description, generator, reconstruction=False) -> MagnetArrangement:
    warns = check_arrangement(magnets)
    return MagnetArrangement(
        tuple(magnets),
        name=name,
        description=description,
        reconstruction=reconstruction,
        generator=generator,
        warnings=tuple(warns),
    )


def halbach_ring(
    radius_mm: float,
    k: int,
    dimensions_mm=SI_OUTER_MAGNET_MM,
    *,
    remanence_T: float = SI_REMANENCE_T,
    orientation: str = "magnetization",
    z_mm: float = 0.0,
) -> MagnetArrangement:
    """A ``k``-magnet Halbach dipole ring of cuboids; the centre field points along +x.

    Parameters
    ----------
    radius_mm : float, mm
        Distance of the magnet centres from the axis.
    k : int
        Number of magnets (>= 4, a multiple of 4 keeps the field along x by symmetry).
    dimensions_mm : (3,) mm
        Cuboid edges along its body axes (the third along z).
    orientation : {"magnetization", "radial"}
        "magnetization": each cuboid is magnetised along its body x axis and turned by 2 theta
        (buildable from ordinary axially magnetised blocks); "radial": body x radial, the
        magnetisation at 2 theta in the array frame.

    Raises
    ------
    InputError
        Overlapping magnets (the ring is too small for them), bad sizes.
    """
    if int(k) != k or k < 2:
        raise InputError(f"k = {k}", key="k", expected="an integer >= 2")
    mags = _ring_magnets(radius_mm, int(k), dimensions_mm, remanence_T, orientation, z_mm, "m")
    gen = {
        "name": "halbach_ring",
        "parameters": {
            "radius_mm": radius_mm,
            "k": int(k),
            "dimensions_mm": list(dimensions_mm),
            "remanence_T": remanence_T,
            "orientation": orientation,
            "z_mm": z_mm,
        },
    }
    return _finish(mags, f"{k}-magnet Halbach ring, R = {radius_mm:g} mm", "", gen)


def four_magnet_array(
    separation_mm: float,
    *,
    dimensions_mm=SI_OUTER_MAGNET_MM,
    remanence_T: float = SI_REMANENCE_T,
) -> MagnetArrangement:
    """The four-magnet Halbach array (SI Fig. S6) at a given separation.

    Magnets on +x, +y, -x, -y; ``separation_mm`` is the distance between the facing inner
    faces of opposite magnets (the free width of the bore). The x-magnets are magnetised along
    +x, the y-magnets along -x (k = 4 Halbach pattern): the centre field points along +x.
    ``dimensions_mm`` = (along x, along y, along z).
    """
    a, b, c = (float(d) for d in dimensions_mm)
    s = float(separation_mm)
    if not (math.isfinite(s) and s > 0):
        raise InputError(f"separation {s}", key="separation_mm", expected="a positive gap, mm")
    spec = [
        ((s / 2 + a / 2, 0.0), (1.0, 0.0, 0.0)),
        ((0.0, s / 2 + b / 2), (-1.0, 0.0, 0.0)),
        ((-(s / 2 + a / 2), 0.0), (1.0, 0.0, 0.0)),
        ((0.0, -(s / 2 + b / 2)), (-1.0, 0.0, 0.0)),
    ]
    mags = [
        Magnet(
            "cuboid",
            (x, y, 0.0),
            u,
            float(remanence_T),
            dimensions_mm=(a, b, c),
            label=lab,
        )
        for ((x, y), u), lab in zip(spec, ("+x", "+y", "-x", "-y"), strict=True)
    ]
    gen = {
        "name": "four_magnet_array",
        "parameters": {
            "separation_mm": s,
            "dimensions_mm": [a, b, c],
            "remanence_T": remanence_T,
        },
    }
    return _finish(
        mags,
        f"four-magnet Halbach array, separation {s:g} mm",
        "SI Fig. S6: four magnets whose separation (gap between opposite inner faces) sets the "
        "centre field",
        gen,
    )


def halbach32_reconstruction(
    radii_mm: tuple[float, float] = RECONSTRUCTION_RADII_MM,
    *,
    remanence_T: float = SI_REMANENCE_T,
) -> MagnetArrangement:
    """A 32-magnet Halbach array built from the SI's magnet sizes: a RECONSTRUCTION.

    Two concentric k = 16 Halbach rings in the z = 0 plane: 8 x 8 x 15 mm^3 magnets at
    ``radii_mm[0]`` and 14 x 14 x 15 mm^3 magnets at ``radii_mm[1]``, all 1.32 T, each cuboid
    turned so that it is magnetised along an edge. The radii (25.5 mm: the closest packing of
    the inner ring, which leaves a free bore of ~39 mm for the objective; 45.5 mm) were chosen so
    that the centre field is the SI's ~216 mT (217.0 mT); the paper's real layout (Fig. 1a) is
    not in our sources.
    """
    r1, r2 = radii_mm
    inner = _ring_magnets(r1, 16, SI_INNER_MAGNET_MM, remanence_T, "magnetization", 0.0, "inner")
    outer = _ring_magnets(r2, 16, SI_OUTER_MAGNET_MM, remanence_T, "magnetization", 0.0, "outer")
    gen = {
        "name": "halbach32_reconstruction",
        "parameters": {"radii_mm": [r1, r2], "remanence_T": remanence_T},
    }
    return _finish(
        inner + outer,
        "32-magnet Halbach array (reconstruction)",
        "RECONSTRUCTION, not the published layout: two k = 16 Halbach rings of the SI's magnet "
        f"sizes (inner 8 x 8 x 15 mm^3 at R = {r1:g} mm, outer 14 x 14 x 15 mm^3 at "
        f"R = {r2:g} mm, Br = {remanence_T:g} T), radii chosen to give the SI's ~216 mT at the "
        "centre. Replace it by your own layout where you know it.",
        gen,
        reconstruction=True,
    )


_GENERATORS = {
    "halbach_ring": halbach_ring,
    "four_magnet_array": four_magnet_array,
    "halbach32_reconstruction": halbach32_reconstruction,
}


def generator_parameters(arr: MagnetArrangement, name: str, *, file=None) -> dict:
    """The parameters of generator ``name`` recorded in ``arr`` (InputError if it has none)."""
    g = arr.generator or {}
    if g.get("name") != name:
        raise InputError(
            f"the arrangement was not made by {name} (generator: {g.get('name')})",
            file=file,
            key="generator.name",
            expected=f"an arrangement written by calib.magnet_arrays.{name}",
        )
    return dict(g["parameters"])


def save_arrangement(arr: MagnetArrangement, path) -> None:
    """Write ``arr`` as an arrangement file (checked by reading it back through the schema)."""
    d = arr.to_dict()
    arrangement_from_dict(d, file=path)
    atomic_write_json(path, d)


def center_field_vs_separation(
    separations_mm, *, dimensions_mm=SI_OUTER_MAGNET_MM, remanence_T: float = SI_REMANENCE_T, **_
) -> pd.DataFrame:
    """Centre field |B(0)| of :func:`four_magnet_array` per separation (SI Fig. S6a).

    Returns a DataFrame ``separation_mm, B_center_mT``. Extra keyword arguments (a recorded
    ``separation_mm``) are ignored so that a generator's parameters can be passed as they are.
    """
    s = np.atleast_1d(np.asarray(separations_mm, float))
    B = [
        float(
            np.linalg.norm(
                four_magnet_array(si, dimensions_mm=dimensions_mm, remanence_T=remanence_T).field_T(
                    np.zeros((1, 3))
                )[0]
            )
        )
        * 1e3
        for si in s
    ]
    return pd.DataFrame({"separation_mm": s, "B_center_mT": B})


def separation_for_field(
    field_mT,
    *,
    separation_range_mm: tuple[float, float] = (14.0, 300.0),
    dimensions_mm=SI_OUTER_MAGNET_MM,
    remanence_T: float = SI_REMANENCE_T,
    **_,
) -> float | np.ndarray:
    """Separation (mm) at which the four-magnet array gives ``field_mT`` at the centre.

    Root of the computed curve (brentq to 1e-9 mm) inside ``separation_range_mm``; the curve is
    checked to be monotonic on a 60-point grid there first.
    """
    lo, hi = (float(v) for v in separation_range_mm)
    a, b = (float(v) for v in dimensions_mm[:2])
    lo = max(lo, max(a, b) + 1e-6)  # below the larger edge the magnets collide
    grid = np.geomspace(lo, hi, 60)
    curve = center_field_vs_separation(grid, dimensions_mm=dimensions_mm, remanence_T=remanence_T)
    Bg = curve["B_center_mT"].to_numpy()
    if not np.all(np.diff(Bg) < 0):
        raise InputError(
            "the centre field is not monotonic in the separation here",
            key="separation_range_mm",
            expected="a range where B(separation) decreases",
        )
    vals = np.atleast_1d(np.asarray(field_mT, float))
    if np.any(vals > Bg[0]) or np.any(vals < Bg[-1]):
        raise InputError(
            f"field {np.asarray(field_mT).tolist()} mT is outside {Bg[-1]:.3g}-{Bg[0]:.4g} mT, "
            f"the range of separations {lo:g}-{hi:g} mm",
            key="field_mT",
            expected=f"{Bg[-1]:.3g} <= field <= {Bg[0]:.4g} mT",
        )

    def f(s, v):
        return (
            center_field_vs_separation([s], dimensions_mm=dimensions_mm, remanence_T=remanence_T)[
                "B_center_mT"
            ].iloc[0]
            - v
        )

    out = np.array([optimize.brentq(f, lo, hi, args=(v,), xtol=1e-9) for v in vals])
    return out if np.ndim(field_mT) else float(out[0])
