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
    # the warning is in the top box and in its section
    assert page.count("branches differ &amp; more") == 2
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
