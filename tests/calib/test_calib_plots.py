"""calib plot functions: they return a Figure (drawn into the caller's axes when given) and
leave matplotlib's global state alone; the step layer saves them."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure

from calib.diameter import bead_diameter_from_chains, plot_diameter
from calib.field import analyze_field_scan, plot_field, read_field_table, separation_calibration
from calib.magnetization import analyze_magnetization, plot_magnetization
from calib.magnetophoresis import analyze_magnetophoresis, plot_magnetophoresis
from calib.percolation import fit_percolation, plot_percolation
from calib.synthetic import (
    chain_table,
    field_line_scan,
    magnetophoresis_tracks,
    percolation_table,
    separation_curve,
    vsm_curve,
)
from labframe.figures import new_axes, save_figure

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """One analysis result of each calib step, from synthetic data, with its plot function."""
    d = tmp_path_factory.mktemp("plots")
    vsm_curve(Ms_Am2_per_kg=20, core_moment_Am2=2e-19, noise_sd_Am2_per_kg=0.05, seed=1).to_csv(
        d / "vsm.csv", index=False
    )
    field_line_scan(
        B0_mT=216.4, curvature_per_mm2=-1e-3, x_mm=np.linspace(-5, 5, 41), noise_mT=0.02, seed=1
    ).to_csv(d / "line.csv", index=False)
    separation_curve(separation_mm=np.linspace(0, 30, 11)).to_csv(d / "sep.csv", index=False)
    perc = percolation_table(
        G0_Pa=600, c_star_wt_percent=2.74, t=1.9, c_wt_percent=np.linspace(2.76, 3.6, 10), seed=1
    )
    tracks = magnetophoresis_tracks(
        n_particles=20, moment_mean_Am2=2.7e-14, moment_spread_rel=0.2, viscosity_Pa_s=0.61,
        gradient_T_per_m=36.3, bead_diameter_um=1.48, frame_interval_s=1.0, n_frames=40, seed=2,
    )  # fmt: skip
    return {
        "magnetization": (plot_magnetization, analyze_magnetization(d / "vsm.csv"), 2),
        "magnetophoresis": (
            plot_magnetophoresis,
            analyze_magnetophoresis(
                tracks,
                viscosity_Pa_s=0.61,
                gradient_T_per_m=36.3,
                field_mT=32.7,
                bead_diameter_um=1.48,
                gradient_axis="x",
            ),  # fmt: skip
            1,
        ),
        "percolation": (
            plot_percolation,
            fit_percolation(perc.c_wt_percent, perc.G_storage_Pa, perc.G_storage_err_Pa),
            2,
        ),
        "field": (
            plot_field,
            analyze_field_scan(read_field_table(d / "line.csv"), region_mm=1.4),
            1,
        ),
        "separation": (plot_field, separation_calibration(read_field_table(d / "sep.csv")), 1),
        "diameter": (
            plot_diameter,
            bead_diameter_from_chains(
                chain_table(bead_diameter_um=1.48, bead_sd_um=0.13, n_chains=20, seed=1)
            ),
            1,
        ),
    }


@pytest.mark.parametrize(
    "name", ["magnetization", "magnetophoresis", "percolation", "field", "separation", "diameter"]
)
def test_plot_returns_a_figure_and_draws_into_given_axes(results, name, tmp_path):
    plot, res, n_axes = results[name]
    fig = plot(res)
    assert isinstance(fig, Figure)
    assert sum(ax.has_data() for ax in fig.axes) == n_axes
    own, ax = new_axes(figsize=(8, 4), ncols=n_axes)
    assert not any(a.has_data() for a in own.axes)
    assert plot(res, ax=ax) is own
    assert sum(a.has_data() for a in own.axes) == n_axes
    png = save_figure(fig, tmp_path / f"{name}.png")
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_wrong_number_of_axes_is_refused(results):
    plot, res, _ = results["percolation"]
    _, ax = new_axes()
    with pytest.raises(ValueError, match="2 matplotlib Axes"):
        plot(res, ax=ax)


def test_no_library_module_switches_the_backend_or_uses_pyplot():
    """matplotlib.use / pyplot in library code changes a notebook user's backend and state."""
    offenders = []
    for pkg in ("labframe", "microrheo", "calib"):
        for path in sorted((REPO / pkg).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Attribute) and node.attr == "use":
                    if isinstance(node.value, ast.Name) and node.value.id == "matplotlib":
                        offenders.append(f"{path.name}:{node.lineno} matplotlib.use")
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    names = [a.name for a in node.names] + [getattr(node, "module", "") or ""]
                    if any("pyplot" in n for n in names):
                        offenders.append(f"{path.name}:{node.lineno} pyplot")
    assert offenders == []
