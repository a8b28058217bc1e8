"""The shared self-contained HTML report module."""

from __future__ import annotations

import io

import numpy as np
import pytest

from labframe.figures import new_axes
from labframe.htmlreport import (
    QuantityRow,
    Section,
    build_html,
    external_references,
    format_value,
    png_data_uri,
    render_png,
    write_html,
)


def _png() -> bytes:
    fig, ax = new_axes(figsize=(3, 2))
    ax.plot([0, 1], [0, 1])
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def test_format_value_rounds_to_the_error():
    assert format_value(1.23456, 0.0123) == ("1.235", "0.012")
    assert format_value(1694.24, 51.6) == ("1694", "52")
    assert format_value(2.655e-14, 8.07e-16) == ("2.655e-14", "8.1e-16")
    assert format_value(32.7, None) == ("32.7", "")
    assert format_value(float("nan"), 1.0)[0] == "n/a"


def test_page_is_self_contained_and_escaped():
    sec = Section(
        "Magnetization <fit>",
        quantities=[QuantityRow("Ms", 20.0, 0.1, "A m^2/kg")],
        figures=[("curve", _png())],
        warnings=["branches differ & more"],
    )
    page = build_html("Report", [sec], provenance=[("input", "a<b>.csv")])
    assert external_references(page) == []
    assert "Magnetization &lt;fit&gt;" in page
    assert "a&lt;b&gt;.csv" in page
    assert page.count("data:image/png;base64,") == 1
    # the warning is listed once, in the top box, and the section links to it
    assert page.count("branches differ &amp; more") == 1
    assert '<a href="#w1">warning 1</a>' in page
    assert "No warnings." not in page


def test_external_references_are_detected():
    bad = [
        '<img src="http://x/y.png">',
        '<link href="style.css" rel="stylesheet">',
        "<style>@import url(foo.css);</style>",
        '<script src="//cdn/x.js"></script>',
        "<div style=\"background:url('a.png')\"></div>",
    ]
    for b in bad:
        assert external_references(b), b
    assert external_references('<a href="#s1">x</a><img src="data:image/png;base64,AA">') == []
    with pytest.raises(ValueError, match="external"):
        write_html("/nonexistent/never.html", bad[0])


def test_png_data_uri_rejects_non_png():
    with pytest.raises(ValueError, match="not a PNG"):
        png_data_uri(b"GIF89a....")


@pytest.mark.chromium
def test_render_in_headless_chromium(tmp_path, chromium_binary):
    secs = [
        Section(
            f"Step {i}",
            quantities=[QuantityRow("x", i * 1.5, 0.1, "um")],
            figures=[("plot", _png())],
        )
        for i in range(3)
    ]
    p = write_html(tmp_path / "r.html", build_html("Render test", secs))
    r = render_png(p, tmp_path / "r.png", chromium=chromium_binary, window_size=(800, 1000))
    assert r.ok, r.report()
    from PIL import Image

    with Image.open(r.png_path) as im:
        a = np.asarray(im.convert("L"))
    assert a.shape == (1000, 800)
    assert a.min() < 100
    assert a.max() > 200


@pytest.mark.chromium
def test_render_reports_a_failed_load(tmp_path, chromium_binary):
    # a page that references a missing local file: Chromium logs the failed load
    p = tmp_path / "bad.html"
    p.write_text(
        '<html><body><img src="missing.png"><script>console.error("boom")</script></body></html>'
    )
    r = render_png(p, tmp_path / "bad.png", chromium=chromium_binary, window_size=(400, 300))
    assert not r.ok
    assert any("boom" in e for e in r.page_errors)  # the console error, logged by Chromium
    assert any("missing.png" in e for e in r.page_errors)  # the reference, found in the page


# --------------------------------------------------------------------------- issue 13, point 8


def test_each_warning_is_listed_once_with_the_sections_that_raised_it():
    secs = [
        Section("A", warnings=["drift is large", "drift is large", "few particles"]),
        Section("B", warnings=["drift  is large"]),  # the same text, other whitespace
    ]
    page = build_html("W", secs, warnings=["few particles", "page only"])
    assert page.count("drift is large") == 1
    assert page.count("few particles") == 1
    assert "3 warning(s)" in page
    # the entry names and links both sections; each section links to its entries
    assert '(in <a href="#s0">A</a>, <a href="#s1">B</a>)' in page
    # page warnings come first: few particles = 1, page only = 2, drift = 3
    assert '<a href="#w1">warning 1</a>, <a href="#w3">warning 3</a>' in page  # section A
    assert "1 warning(s) for this section" in page  # section B


def test_synthetic_sections_are_marked_and_truths_sit_beside_recovered_values():
    sec = Section(
        "Simulated chain",
        quantities=[QuantityRow("G", 1.02, 0.05, "Pa", truth=1.0), QuantityRow("n", 3.0)],
        synthetic=True,
    )
    page = build_html("S", [sec, Section("Measured", quantities=[QuantityRow("x", 1.0, 0.1)])])
    assert page.count("SYNTHETIC DATA") == 1
    assert '<section id="s0" class="synthetic">' in page
    assert '<section id="s1">' in page
    assert "<th>generated truth</th><th>deviation</th>" in page
    assert page.count("<th>generated truth</th>") == 1  # only where a truth is given
    # (1.02 - 1.0) / 0.05 = +0.4 standard errors
    assert '<td class="num truth">1.000</td><td class="num">+0.4 \u03c3</td>' in page


def _interactive_page(tmp_path, *, wide: bool):
    import pandas as pd

    from labframe import columns as C
    from microrheo.report import moduli_plot, msd_plot
    from microrheo.synthetic import moduli_kelvin_voigt, msd_kelvin_voigt

    lag = np.geomspace(0.01, 10, 20)
    m = msd_kelvin_voigt(lag, dims=2, bead_radius_um=0.5, G_Pa=0.5, viscosity_Pa_s=0.05,
                         temperature_K=295.0)  # fmt: skip
    msd = pd.DataFrame({C.LAG_S: lag, C.MSD_UM2: m, C.MSD_SEM_UM2: 0.05 * m})
    pp = pd.concat(pd.DataFrame({C.PARTICLE: p, C.LAG_S: lag, C.MSD_UM2: m * (0.8 + 0.1 * p)})
                   for p in range(5))  # fmt: skip
    w = np.geomspace(0.1, 100, 25)
    gp, gpp = moduli_kelvin_voigt(w, G_Pa=0.5, viscosity_Pa_s=0.05)
    mod = pd.DataFrame({C.OMEGA_RAD_S: w, C.G_STORAGE_PA: gp, C.G_LOSS_PA: gpp,
                        C.G_STORAGE_LOW_PA: 0.9 * gp, C.G_STORAGE_HIGH_PA: 1.1 * gp,
                        C.G_LOSS_LOW_PA: 0.9 * gpp, C.G_LOSS_HIGH_PA: 1.1 * gpp})  # fmt: skip
    tables = []
    if wide:  # what overflowed at 1400 px: many columns, long unbroken strings
        cols = [f"column_{i}_with_a_long_name" for i in range(30)]
        tables = [
            ("wide", cols, [[1.234567] * 30, ["/a/very/long/path/" + "x" * 300] + [2.0] * 29])
        ]
    sec = Section("Microrheology", plots=[msd_plot(msd, pp), moduli_plot(mod)], tables=tables,
                  synthetic=True, quantities=[QuantityRow("G", 0.51, 0.02, "Pa", truth=0.5)])  # fmt: skip
    page = build_html("Interactive", [sec], provenance=[("input", "/p/" + "y" * 500)])
    return write_html(tmp_path / "i.html", page), page


def test_interactive_plots_are_inline_data_and_script(tmp_path):
    _, page = _interactive_page(tmp_path, wide=False)
    assert external_references(page) == []
    assert page.count('<canvas class="iplot"') == 2
    assert page.count('<script type="application/json"') == 2
    assert page.count("<script>") == 1  # the drawing code, once per page
    assert "crossover" in page  # Kelvin-Voigt moduli cross at G/eta = 10 rad/s


@pytest.mark.chromium
def test_report_fits_1400_px_and_its_plots_zoom_without_script_errors(tmp_path, chromium_binary):
    from labframe.htmlreport import probe_page

    p, _ = _interactive_page(tmp_path, wide=True)
    zoom = (
        "var c=document.querySelector('canvas.iplot'),a=JSON.parse(c.getAttribute('data-view'));"
        "c.iplotZoom(300,200,0.5);var b=JSON.parse(c.getAttribute('data-view'));"
        "var body=document.body.getBoundingClientRect().right,over=[];"
        "document.querySelectorAll('.scroll,figure,section').forEach(function(e){"
        "if(e.getBoundingClientRect().right>body+0.5)over.push(e.tagName+'.'+e.className);});"
        "return {before:a,after:b,over:over,n:document.querySelectorAll('canvas.iplot').length,"
        "w:c.width};"
    )
    r = probe_page(p, script=zoom, chromium=chromium_binary, window_size=(1400, 900))
    assert r["errors"] == []
    assert r["scrollWidth"] <= 1400  # no horizontal overflow of the page
    assert r["result"]["over"] == []  # every block inside the page column
    res = r["result"]
    assert res["n"] == 2
    assert res["w"] > 0  # the canvas was drawn at its laid-out size
    span = lambda v, k: v[k][1] - v[k][0]  # noqa: E731
    assert span(res["after"], "x") == pytest.approx(0.5 * span(res["before"], "x"), rel=1e-9)
    assert span(res["after"], "y") == pytest.approx(0.5 * span(res["before"], "y"), rel=1e-9)
    shot = render_png(p, tmp_path / "i.png", chromium=chromium_binary, window_size=(1400, 2000))
    assert shot.ok, shot.report()


@pytest.mark.chromium
def test_the_old_layout_overflowed_and_the_probe_sees_it(tmp_path, chromium_binary):
    """The probe can fail: a bare wide table (as the old CSS left it) overflows 1400 px."""
    from labframe.htmlreport import probe_page

    cells = "".join(f"<td>{'z' * 40}</td>" for _ in range(40))
    p = tmp_path / "old.html"
    p.write_text(f"<html><head></head><body><table><tr>{cells}</tr></table></body></html>")
    r = probe_page(p, chromium=chromium_binary, window_size=(1400, 900))
    assert r["scrollWidth"] > 1400
