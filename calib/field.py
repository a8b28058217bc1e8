"""Field maps (SI S5, S6): centre field and homogeneity from a Gaussmeter scan, and the
four-magnet array's centre field versus magnet separation.

Input tables (CSV/TSV, units in the names):

* line scan: ``x_mm, B_mT`` (positions from the array centre);
* grid scan: ``x_mm, y_mm, B_mT``;
* separation calibration: ``separation_mm, B_mT`` (centre field per magnet separation).

Centre field: value at the centre (default x = 0, y = 0) of a least-squares quadratic
(line: ``B0 + b1 x + b2 x^2``; grid: full quadratic surface) through the points inside the
region, with its standard error. Homogeneity: the peak-to-peak deviation of the measured points
inside the region relative to the centre field, ``(B_max - B_min) / B0 * 1e6`` ppm (the usual
magnet definition); its standard error is ``sqrt(2) s / B0`` with ``s`` the residual scatter
about the quadratic. The quadratic's own peak-to-peak over the region (noise-free) is reported
too. Region: a line segment of length ``region_mm`` centred on the centre, or a centred square
of area ``region_mm2`` (side ``sqrt(region_mm2)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import interpolate, optimize

from calib._io import read_result, read_table, require_columns
from labframe.errors import InputError

__all__ = [
    "FieldCalibration",
    "FieldMapResult",
    "analyze_field_scan",
    "read_field_table",
    "separation_calibration",
]


def read_field_table(path) -> pd.DataFrame:
    """Read a field table and say what kind it is (``df.attrs['kind']``: line, grid, separation)."""
    df = read_table(path, what="field scan")
    if "B_mT" not in df.columns:
        alt = [c for c in df.columns if c.startswith("B")]
        raise InputError(
            f"no B_mT column (found {alt or list(df.columns)})",
            file=path,
            key="B_mT",
            expected="x_mm, B_mT | x_mm, y_mm, B_mT | separation_mm, B_mT",
        )
    if "separation_mm" in df.columns:
        kind, cols = "separation", ["separation_mm", "B_mT"]
    elif "x_mm" in df.columns and "y_mm" in df.columns:
        kind, cols = "grid", ["x_mm", "y_mm", "B_mT"]
    elif "x_mm" in df.columns:
        kind, cols = "line", ["x_mm", "B_mT"]
    else:
        raise InputError(
            f"no position column in {list(df.columns)}",
            file=path,
            key="x_mm",
            expected="x_mm (mm), x_mm + y_mm, or separation_mm",
        )
    d = require_columns(df, cols, file=path)
    out = pd.DataFrame(d)
    out.attrs["kind"] = kind
    return out


@dataclass(frozen=True)
class FieldMapResult:
    """Centre field and homogeneity of a scan.

    Attributes
    ----------
    kind : "line" or "grid"
    center_field_mT, center_field_stderr_mT : float
    homogeneity_ppm, homogeneity_stderr_ppm : float
        Peak-to-peak of the measured points in the region / centre field.
    homogeneity_fit_ppm : float
        Peak-to-peak of the fitted quadratic over the region.
    region : str
        Description of the region.
    n_in_region : int
    noise_sd_mT : float
        Scatter about the quadratic (NaN without residual dof).
    scan : DataFrame
    center_mm : tuple
    warnings : tuple of str
    """

    kind: str
    center_field_mT: float
    center_field_stderr_mT: float
    homogeneity_ppm: float
    homogeneity_stderr_ppm: float
    homogeneity_fit_ppm: float
    region: str
    n_in_region: int
    noise_sd_mT: float
    scan: pd.DataFrame = field(repr=False)
    center_mm: tuple = (0.0, 0.0)
    region_half_mm: float = float("nan")
    coefficients: tuple = ()
    warnings: tuple[str, ...] = ()

    def report(self) -> str:
        s = (
            f"field map ({self.kind}, {len(self.scan)} points): centre field "
            f"{self.center_field_mT:.5g} +- {self.center_field_stderr_mT:.2g} mT; homogeneity "
            f"over {self.region}: {self.homogeneity_ppm:.4g} +- {self.homogeneity_stderr_ppm:.2g}"
            f" ppm ({self.n_in_region} points; quadratic fit {self.homogeneity_fit_ppm:.4g} ppm)"
        )
        return "\n".join([s] + [f"WARNING: {w}" for w in self.warnings])


def _design(kind, x, y=None):
    if kind == "line":
        return np.column_stack([np.ones_like(x), x, x**2])
    return np.column_stack([np.ones_like(x), x, y, x**2, x * y, y**2])


def analyze_field_scan(
    scan,
    *,
    region_mm: float | None = None,
    region_mm2: float | None = None,
    center_mm: tuple[float, float] = (0.0, 0.0),
    file=None,
) -> FieldMapResult:
    """Centre field and homogeneity of a line or grid scan (see the module docstring).

    Parameters
    ----------
    scan : DataFrame or path
        ``x_mm, B_mT`` or ``x_mm, y_mm, B_mT``.
    region_mm : float
        Line scan: length of the central segment, mm. Grid: side of the central square, mm.
    region_mm2 : float
        Grid: area of the central square, mm^2 (the SI quotes "the central 2 mm^2").
    center_mm : (x, y)
        Centre of the array in scan coordinates, mm.
    """
    if not isinstance(scan, pd.DataFrame):
        file = str(scan)
        scan = read_field_table(scan)
    kind = scan.attrs.get("kind") or ("grid" if "y_mm" in scan.columns else "line")
    if kind == "separation":
        raise InputError(
            "this is a separation calibration table",
            file=file,
            key="separation_mm",
            expected="a line or grid scan (x_mm, B_mT)",
        )
    if (region_mm is None) == (region_mm2 is None):
        raise InputError(
            "give exactly one of region_mm and region_mm2",
            file=file,
            key="region_mm",
            expected="the central region's size",
        )
    if region_mm2 is not None and kind == "line":
        raise InputError(
            "an area needs a grid scan",
            file=file,
            key="region_mm2",
            expected="--region-mm (length) for a line scan",
        )
    size = region_mm if region_mm is not None else math.sqrt(float(region_mm2))
    if not (math.isfinite(size) and size > 0):
        raise InputError(
            f"region size {size}", file=file, key="region_mm", expected="a positive size"
        )
    half = size / 2
    x = scan["x_mm"].to_numpy(float) - center_mm[0]
    y = scan["y_mm"].to_numpy(float) - center_mm[1] if kind == "grid" else None
    B = scan["B_mT"].to_numpy(float)
    warns = []
    pos = np.column_stack([x] if y is None else [x, y])
    if len(np.unique(pos, axis=0)) < len(pos):
        raise InputError(
            "duplicated scan positions", file=file, key="x_mm", expected="one B per position"
        )
    if kind == "line":
        inside = np.abs(x) <= half + 1e-12
        region = f"{size:g} mm (|x - x0| <= {half:g} mm)"
        if x.min() > -half or x.max() < half:
            warns.append(
                f"the scan ({x.min():g} to {x.max():g} mm from the centre) does not "
                f"cover the whole region of {size:g} mm"
            )
        if not (x.min() <= 0 <= x.max()):
            raise InputError(
                f"the centre x = {center_mm[0]} mm is outside the scan",
                file=file,
                key="x_mm",
                expected="a scan through the centre",
            )
    else:
        inside = (np.abs(x) <= half + 1e-12) & (np.abs(y) <= half + 1e-12)
        region = f"{size**2:g} mm^2 (square of side {size:g} mm)"
        if x.min() > -half or x.max() < half or y.min() > -half or y.max() < half:
            warns.append("the scan does not cover the whole region")
    npar = 3 if kind == "line" else 6
    n_in = int(inside.sum())
    if n_in < npar:
        # use the nearest points for the centre fit, but the homogeneity needs the region
        raise InputError(
            f"only {n_in} scan points inside the region of {region}",
            file=file,
            key="region_mm",
            expected=f"at least {npar} points in the region",
        )
    A = _design(kind, x[inside], None if y is None else y[inside])
    coef, *_ = np.linalg.lstsq(A, B[inside], rcond=None)
    dof = n_in - npar
    resid = B[inside] - A @ coef
    if dof > 0:
        s = math.sqrt(float(resid @ resid) / dof)
        cov = s**2 * np.linalg.inv(A.T @ A)
        B0_se = math.sqrt(cov[0, 0])
    else:
        s = float("nan")
        B0_se = float("nan")
        warns.append("no residual degrees of freedom in the region: uncertainties unavailable")
    B0 = float(coef[0])
    if B0 <= 0:
        raise InputError(
            f"centre field {B0:.3g} mT is not positive",
            file=file,
            key="B_mT",
            expected="field magnitudes > 0",
        )
    Bin = B[inside]
    hom = (Bin.max() - Bin.min()) / B0 * 1e6
    hom_se = math.sqrt(2) * s / B0 * 1e6
    # quadratic over the region
    g = np.linspace(-half, half, 101)
    if kind == "line":
        Bf = _design(kind, g) @ coef
    else:
        GX, GY = np.meshgrid(g, g)
        Bf = _design(kind, GX.ravel(), GY.ravel()) @ coef
    hom_fit = float((Bf.max() - Bf.min()) / B0 * 1e6)
    if np.isfinite(hom_se) and hom > 3 * max(hom_fit, 1e-9) and hom_se > 0.3 * hom:
        warns.append(
            f"the peak-to-peak homogeneity ({hom:.3g} ppm) is dominated by measurement "
            f"noise ({s:.2g} mT); the quadratic gives {hom_fit:.3g} ppm"
        )
    if n_in < 5:
        warns.append(f"only {n_in} points in the region: the homogeneity is poorly sampled")
    return FieldMapResult(
        kind,
        B0,
        B0_se,
        float(hom),
        float(hom_se),
        hom_fit,
        region,
        n_in,
        s,
        scan,
        tuple(center_mm),
        half,
        tuple(float(v) for v in coef),
        tuple(warns),
    )


@dataclass(frozen=True)
class FieldCalibration:
    """Centre field versus magnet separation (four-magnet array, SI Fig. S6a).

    A monotone cubic (PCHIP) through the measured points; the inverse is available when the
    field is strictly monotonic in the separation.
    """

    separation_mm: np.ndarray
    B_mT: np.ndarray
    warnings: tuple[str, ...] = ()

    def field_at(self, separation_mm):
        """Centre field (mT) at ``separation_mm`` inside the calibrated range."""
        s = np.asarray(separation_mm, dtype=float)
        if np.any(s < self.separation_mm[0]) or np.any(s > self.separation_mm[-1]):
            raise InputError(
                f"separation {separation_mm} mm is outside the calibrated range "
                f"{self.separation_mm[0]:g}-{self.separation_mm[-1]:g} mm",
                key="separation_mm",
                expected="no extrapolation",
            )
        return interpolate.PchipInterpolator(self.separation_mm, self.B_mT)(s)

    def separation_for(self, field_mT):
        """Separation (mm) that gives ``field_mT`` at the centre."""
        dB = np.diff(self.B_mT)
        if not (np.all(dB > 0) or np.all(dB < 0)):
            raise InputError(
                "the field is not monotonic in the separation",
                key="B_mT",
                expected="a monotonic calibration curve to invert",
            )
        b = np.atleast_1d(np.asarray(field_mT, dtype=float))
        if np.any(b < self.B_mT.min()) or np.any(b > self.B_mT.max()):
            raise InputError(
                f"field {field_mT} mT is outside the calibrated range "
                f"{self.B_mT.min():g}-{self.B_mT.max():g} mT",
                key="field_mT",
                expected="no extrapolation",
            )
        f = interpolate.PchipInterpolator(self.separation_mm, self.B_mT)
        lo, hi = float(self.separation_mm[0]), float(self.separation_mm[-1])
        # the exact inverse of the forward interpolant (PCHIP keeps it monotonic)
        out = np.array(
            [optimize.brentq(lambda x, v=v: float(f(x)) - v, lo, hi, xtol=1e-12) for v in b]
        )
        return out if np.ndim(field_mT) else float(out[0])

    def to_dict(self) -> dict:
        return {
            "model": "pchip",
            "separation_mm": self.separation_mm.tolist(),
            "B_mT": self.B_mT.tolist(),
        }

    @classmethod
    def load(cls, path) -> FieldCalibration:
        """From a ``calib field`` output folder (or its result.json) of a separation table."""
        p = Path(path)
        p = p / "result.json" if p.is_dir() else p

        res = read_result(p)  # validated against calib/schemas/result.schema.json
        try:
            cal = res["details"]["calibration"]
            table = pd.DataFrame({"separation_mm": cal["separation_mm"], "B_mT": cal["B_mT"]})
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(
                f"not a separation calibration: {exc}",
                file=p,
                key="details.calibration",
                expected="'calib field' output of a separation_mm, B_mT table",
            ) from None
        return separation_calibration(table, file=str(p))


def separation_calibration(table, *, file=None) -> FieldCalibration:
    """Build a :class:`FieldCalibration` from ``separation_mm, B_mT`` (DataFrame or path)."""
    if not isinstance(table, pd.DataFrame):
        file = str(table)
        table = read_field_table(table)
    if "separation_mm" not in table.columns:
        raise InputError(
            "no separation_mm column",
            file=file,
            key="separation_mm",
            expected="separation_mm, B_mT",
        )
    s = table["separation_mm"].to_numpy(float)
    B = table["B_mT"].to_numpy(float)
    if s.size < 3:
        raise InputError(
            f"{s.size} points", file=file, key="separation_mm", expected="at least 3 separations"
        )
    o = np.argsort(s, kind="stable")
    s, B = s[o], B[o]
    if np.any(np.diff(s) == 0):
        raise InputError(
            "duplicated separation values",
            file=file,
            key="separation_mm",
            expected="one field per separation",
        )
    if np.any(s < 0) or np.any(B < 0):
        raise InputError(
            "negative separation or field", file=file, key="separation_mm", expected="values >= 0"
        )
    warns = []
    dB = np.diff(B)
    if not (np.all(dB > 0) or np.all(dB < 0)):
        warns.append(
            "the centre field is not monotonic in the separation: the curve cannot be "
            "inverted (field -> separation)"
        )
    return FieldCalibration(s, B, tuple(warns))


def plot_field(res: FieldMapResult | FieldCalibration, *, ax=None):
    """Plot a line scan (region shaded), a grid scan (colour map) or a separation curve.

    Parameters
    ----------
    res : FieldMapResult or FieldCalibration
        A field scan analysis or a separation calibration.
    ax : matplotlib Axes, optional
        Axes for the scan or the calibration curve (default: a new figure).

    Returns
    -------
    Figure
        The field plot, in ``ax.figure`` when ``ax`` is given; the caller saves it
        (:func:`labframe.figures.save_figure`).
    """
    from labframe.figures import new_axes, pm_label  # matplotlib (~0.5 s) only when plotting

    fig, ax = new_axes(ax, figsize=(6.4, 4.0))
    if isinstance(res, FieldCalibration):
        ss = np.linspace(res.separation_mm[0], res.separation_mm[-1], 200)
        ax.plot(res.separation_mm, res.B_mT, "s", ms=4, label="measured")
        ax.plot(ss, res.field_at(ss), "k-", lw=1, label="PCHIP interpolant")
        ax.set_xlabel("magnet separation (mm)")
        ax.set_ylabel("centre field B (mT)")
        ax.legend(fontsize=8)
    elif res.kind == "line":
        x = res.scan["x_mm"].to_numpy(float)
        ax.plot(x, res.scan["B_mT"], "o", ms=3)
        ax.axvspan(
            res.center_mm[0] - res.region_half_mm,
            res.center_mm[0] + res.region_half_mm,
            color="orange",
            alpha=0.2,
            label="region: "
            + pm_label("homogeneity", res.homogeneity_ppm, res.homogeneity_stderr_ppm, "ppm"),
        )
        xx = np.linspace(-res.region_half_mm, res.region_half_mm, 100)
        ax.plot(xx + res.center_mm[0], _design("line", xx) @ np.array(res.coefficients), "k-", lw=1)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("B (mT)")
        ax.legend(fontsize=8)
    else:
        sc = ax.scatter(res.scan["x_mm"], res.scan["y_mm"], c=res.scan["B_mT"], s=12)
        fig.colorbar(sc, ax=ax, label="B (mT)")
        h = res.region_half_mm
        cx, cy = res.center_mm
        ax.plot(
            [cx - h, cx + h, cx + h, cx - h, cx - h],
            [cy - h, cy - h, cy + h, cy + h, cy - h],
            "r-",
            lw=1,
        )
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_aspect("equal")
    if not isinstance(res, FieldCalibration):
        ax.set_title(
            pm_label("centre field", res.center_field_mT, res.center_field_stderr_mT, "mT")
            + ", "
            + pm_label("homogeneity", res.homogeneity_ppm, res.homogeneity_stderr_ppm, "ppm"),
            fontsize=9,
        )
    return fig
