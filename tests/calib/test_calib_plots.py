"""calib plot functions: they return a Figure (drawn into the caller's axes when given) and
leave matplotlib's global state alone; the step layer saves them."""

from __future__ import annotations

import ast
from pathlib import Path

import pandas as pd
import pytest
from matplotlib.figure import Figure

from calib.diameter import bead_diameter_from_chains, plot_diameter
from calib.field import analyze_field_scan, plot_field, read_field_table, separation_calibration
from calib.magnetization import analyze_magnetization, plot_magnetization
from calib.magnetophoresis import analyze_magnetophoresis, plot_magnetophoresis
from calib.percolation import fit_percolation, plot_percolation
from labframe.figures import new_axes, save_figure

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def results(calib_inputs):
    """One analysis result of each calib step, from the synthetic inputs, with its plot function."""
    d = calib_inputs
    perc = pd.read_csv(d / "perc.csv")
    tracks = pd.read_csv(d / "tracks.csv")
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
        "grid": (
            plot_field,
            analyze_field_scan(read_field_table(d / "grid.csv"), region_mm2=4.0),
            1,  # and its colour bar
        ),
        "separation": (plot_field, separation_calibration(read_field_table(d / "sep.csv")), 1),
        "diameter": (
            plot_diameter,
            bead_diameter_from_chains(d / "chains.csv"),
            1,
        ),
    }


@pytest.mark.parametrize(
    "name",
    ["magnetization", "magnetophoresis", "percolation", "field", "grid", "separation", "diameter"],
)
def test_plot_returns_a_figure_and_draws_into_given_axes(results, name, tmp_path):
    plot, res, n_panels = results[name]
    colour_bar = int(name == "grid")
    fig = plot(res)
    assert isinstance(fig, Figure)
    assert sum(ax.has_data() for ax in fig.axes) == n_panels + colour_bar
    own, ax = new_axes(figsize=(8, 4), ncols=n_panels)
    assert not any(a.has_data() for a in own.axes)
    assert plot(res, ax=ax) is own
    assert sum(a.has_data() for a in own.axes) == n_panels + colour_bar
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


# --------------------------------------------------------------------------- publication figures


def _texts(fig) -> str:
    parts = [t.get_text() for t in fig.texts]
    for ax in fig.axes:
        parts.append(ax.get_title())
        leg = ax.get_legend()
        if leg is not None:
            parts += [t.get_text() for t in leg.get_texts()]
    return "\n".join(parts)


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        (
            "percolation",
            [r"G0 = \d+ ± \d+ Pa", r"c\* = [\d.]+ ± [\d.]+ wt%", r"t = [\d.]+ ± [\d.]+"],
        ),
        ("magnetization", [r"Ms = [\d.]+ ± [\d.]+ A m\$\^2\$/kg"]),
        ("magnetophoresis", [r"moment = [\d.e+-]+ ± [\d.e+-]+ A m", r"spread = [\d.]+ ± [\d.]+ %"]),
        ("diameter", [r"d = [\d.]+ ± [\d.]+ um"]),
        ("field", [r"centre field = [\d.]+ ± [\d.]+ mT", r"homogeneity = \d+ ± \d+ ppm"]),
    ],
)
def test_fit_titles_and_labels_carry_their_uncertainties(results, name, expected):
    import re

    plot, res, _ = results[name]
    text = _texts(plot(res))
    for pattern in expected:
        assert re.search(pattern, text), (pattern, text)
    assert "+-" not in text


def _overlapping_tick_labels(fig, axis) -> list[tuple[str, str]]:
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    labels = [t for t in axis.get_ticklabels(minor=False) + axis.get_ticklabels(minor=True)
              if t.get_visible() and t.get_text()]  # fmt: skip
    lo, hi = sorted(axis.get_view_interval())
    labels = [
        t for t in labels if lo <= (t.get_position()[0 if axis.axis_name == "x" else 1]) <= hi
    ]
    boxes = [(t.get_text(), t.get_window_extent(renderer)) for t in labels]
    return [
        (a, b) for i, (a, ba) in enumerate(boxes) for b, bb in boxes[i + 1 :] if ba.overlaps(bb)
    ]


@pytest.mark.parametrize(
    "c_wt_percent",
    [
        [3.0, 3.05, 3.1, 3.15, 3.2, 3.25, 3.3],  # c - c* within one decade: minor labels before
        [2.9, 2.95, 3.0, 3.1],  # less than a decade, three points
        [2.76, 2.78, 2.8, 2.85, 2.9, 3.0, 3.1, 3.25, 3.4, 3.6],  # two decades
    ],
)
def test_percolation_log_axes_have_legible_plain_tick_labels(c_wt_percent):
    from calib.synthetic import percolation_table

    t = percolation_table(G0_Pa=600, c_star_wt_percent=2.74, t=1.9, c_wt_percent=c_wt_percent,
                          rel_noise=0.05, seed=1)  # fmt: skip
    fig = plot_percolation(fit_percolation(t.c_wt_percent, t.G_storage_Pa, t.G_storage_err_Pa))
    log_ax = fig.axes[1]
    for axis in (log_ax.xaxis, log_ax.yaxis):
        assert _overlapping_tick_labels(fig, axis) == []
        shown = [t.get_text() for t in axis.get_ticklabels() if t.get_text()]
        assert len(shown) >= 2  # the axis is still labelled
        assert not any("times" in s or "^" in s for s in shown), shown  # plain numbers
