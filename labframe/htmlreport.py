"""Self-contained HTML reports: one page, inline CSS, plots as base64 PNG, no network at all.

Used by ``calib report`` and ``chainshape report``. A page is built from :class:`Section`
objects (quantity tables with value +- stderr and unit, figures, free tables, warnings) plus a
provenance table. Warnings are shown in a highlighted box at the top of the page and in their
section. :func:`render_png` renders a page with headless Chromium (for tests and previews) and
reports what went wrong; :func:`external_references` lists anything that would touch a network.

Examples
--------
>>> sec = Section("Magnetization", quantities=[QuantityRow("Ms", 20.1, 0.2, "A m^2/kg")])
>>> page = build_html("Calibration", [sec], provenance=[("input", "vsm.csv")])
>>> external_references(page)
[]
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import json
import math
import os
import re
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from labframe.records import atomic_write_text, toolkit_version

__all__ = [
    "InteractivePlot",
    "QuantityRow",
    "RenderResult",
    "Section",
    "Series",
    "build_html",
    "external_references",
    "format_value",
    "png_data_uri",
    "probe_page",
    "render_png",
    "write_html",
]


@dataclass(frozen=True)
class QuantityRow:
    """One row of a quantity table: ``name = value +- stderr unit`` and a note.

    ``truth`` is the value the synthetic data were generated with (same unit), shown in a
    "generated truth" column beside the recovered value, with the deviation in standard errors.
    """

    name: str
    value: float | str | None
    stderr: float | None = None
    unit: str = ""
    note: str = ""
    truth: float | None = None


@dataclass(frozen=True)
class Series:
    """One data series of an :class:`InteractivePlot`.

    Attributes
    ----------
    label : str
        Legend text.
    x, y : sequence of float
        Data (non-finite values break a line; non-positive ones are skipped on a log axis).
    kind : {"line", "points", "band"}
        A band fills between ``low`` and ``high`` (``y`` is ignored).
    low, high : sequence of float, optional
        Band limits; for ``points``, error bars.
    color : str
        CSS colour.
    width : float
        Line width or point radius, px.
    alpha : float
        Opacity, 0-1.
    legend : bool
        False leaves it out of the legend (e.g. the 2nd to last of many per-particle curves).
    """

    label: str
    x: Sequence[float]
    y: Sequence[float] = ()
    kind: str = "line"
    low: Sequence[float] | None = None
    high: Sequence[float] | None = None
    color: str = "#1f77b4"
    width: float = 1.5
    alpha: float = 1.0
    legend: bool = True


@dataclass
class InteractivePlot:
    """A zoomable, pannable plot drawn in the page by a few lines of inline JavaScript.

    The data travel inside the page (a JSON ``<script>`` block) and are drawn on a canvas:
    mouse wheel zooms around the pointer, dragging pans, a double click resets. Nothing is
    fetched.

    Attributes
    ----------
    title, xlabel, ylabel : str
    series : list of Series
    xlog, ylog : bool
        Logarithmic axes.
    vlines, hlines : list of (position, label, colour)
        Marker lines (a crossover, a plateau).
    """

    title: str
    xlabel: str
    ylabel: str
    series: list[Series] = field(default_factory=list)
    xlog: bool = False
    ylog: bool = False
    vlines: list[tuple[float, str, str]] = field(default_factory=list)
    hlines: list[tuple[float, str, str]] = field(default_factory=list)

    def to_dict(self) -> dict:
        def arr(v):
            return None if v is None else [_finite_or_none(x) for x in v]

        return {
            "title": self.title,
            "xlabel": self.xlabel,
            "ylabel": self.ylabel,
            "xlog": self.xlog,
            "ylog": self.ylog,
            "series": [
                {
                    "label": se.label,
                    "kind": se.kind,
                    "x": arr(se.x),
                    "y": arr(se.y),
                    "low": arr(se.low),
                    "high": arr(se.high),
                    "color": se.color,
                    "width": se.width,
                    "alpha": se.alpha,
                    "legend": se.legend,
                }
                for se in self.series
            ],
            "vlines": [[_finite_or_none(v), lab, col] for v, lab, col in self.vlines],
            "hlines": [[_finite_or_none(v), lab, col] for v, lab, col in self.hlines],
        }


def _finite_or_none(x):
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


@dataclass
class Section:
    """A titled block of the page.

    Attributes
    ----------
    title : str
    quantities : list of QuantityRow
    figures : list of (caption, PNG bytes or path)
    tables : list of (caption, column names, rows)
    paragraphs : list of str
    warnings : list of str
        Listed once, in the warning box at the top of the page (which names and links the
        section); the section links to its entries there.
    plots : list of InteractivePlot
        Zoomable plots (MSD, moduli...), drawn from data inside the page.
    synthetic : bool
        The section shows synthetic (generated) data: marked so on the page.
    alerts : list of str
        Shown in a highlighted box inside the section itself (e.g. the stages that are missing
        or failed), not folded into the page's warning list.
    """

    title: str
    quantities: list[QuantityRow] = field(default_factory=list)
    figures: list[tuple[str, bytes | str | os.PathLike]] = field(default_factory=list)
    tables: list[tuple[str, Sequence[str], Sequence[Sequence]]] = field(default_factory=list)
    paragraphs: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    plots: list[InteractivePlot] = field(default_factory=list)
    synthetic: bool = False
    alerts: list[str] = field(default_factory=list)


_CSS = """
*{box-sizing:border-box}
body{font-family:-apple-system,'Segoe UI',Helvetica,Arial,sans-serif;margin:2em auto;
max-width:1100px;color:#222;line-height:1.4;padding:0 1em;overflow-wrap:break-word}
p,li,figcaption{overflow-wrap:anywhere}
h1{font-size:1.6em;border-bottom:2px solid #446;padding-bottom:.2em}
h2{font-size:1.25em;margin-top:1.8em;color:#335}
.scroll{max-width:100%;overflow-x:auto;margin:.6em 0}
table{border-collapse:collapse;margin:0;max-width:100%}
.tcap{font-weight:600;margin-top:.8em}
th,td{border:1px solid #bbb;padding:.25em .6em;text-align:left;vertical-align:top}
td{overflow-wrap:anywhere;min-width:5em}
th{background:#eef;overflow-wrap:normal}
td.num{text-align:right;font-family:Menlo,Consolas,monospace;white-space:nowrap}
table.quantities{table-layout:fixed;width:100%}
table.quantities col.name{width:22%}table.quantities col.v{width:13%}
table.quantities col.u{width:10%}
td.truth{background:#eef7ee}
.warnings{background:#fff3cd;border:2px solid #e0a800;padding:.6em 1em;margin:1em 0}
.warnings h2,.warnings h3{margin:.2em 0;color:#8a5a00}
.warnings .where{font-size:.85em;color:#6b5200}
.warnref{background:#fff3cd;border-left:4px solid #e0a800;padding:.3em .8em;margin:.6em 0}
.ok{background:#e8f5e9;border:1px solid #7cb342;padding:.4em 1em}
section.synthetic{border-left:6px solid #7b3fa0;padding-left:1em;
background:repeating-linear-gradient(135deg,#fff,#fff 14px,#f7f0fb 14px,#f7f0fb 28px)}
.synthetic-mark{display:inline-block;background:#7b3fa0;color:#fff;font-size:.7em;
font-weight:700;letter-spacing:.05em;padding:.15em .5em;border-radius:3px;margin-left:.6em;
vertical-align:middle}
figure{margin:1em 0}
figure img{max-width:100%;height:auto;border:1px solid #ddd}
figure canvas.iplot{width:100%;max-width:900px;height:440px;border:1px solid #ddd;
cursor:grab;touch-action:none;display:block}
figcaption{font-size:.9em;color:#555}
.prov td{font-size:.85em;word-break:break-all}
footer{margin-top:2em;font-size:.8em;color:#777}
"""


def format_value(value, stderr=None) -> tuple[str, str]:
    """``(value_text, stderr_text)`` with the value rounded to the stderr's 2 significant digits."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a", ""
    if isinstance(value, str):
        return value, "" if stderr is None else str(stderr)
    v = float(value)
    if stderr is None or not math.isfinite(float(stderr)) or float(stderr) <= 0:
        return f"{v:.5g}", ("" if stderr is None else ("0" if stderr == 0 else "n/a"))
    s = float(stderr)
    exp_s = math.floor(math.log10(s))
    use_sci = v != 0 and (abs(v) < 1e-3 or abs(v) >= 1e5)
    if use_sci:
        e = math.floor(math.log10(abs(v)))
        digits = max(e - exp_s + 1, 1)
        return f"{v:.{digits}e}", f"{s:.2g}"
    decimals = max(1 - exp_s, 0)
    return f"{v:.{decimals}f}", f"{s:.{decimals}f}" if decimals else f"{s:.2g}"


def png_data_uri(png: bytes | str | os.PathLike) -> str:
    """``data:image/png;base64,...`` for PNG bytes or a PNG file."""
    data = png if isinstance(png, bytes) else Path(png).read_bytes()
    if not data.startswith(b"\x89PNG\r\n\x1a\n"):
        raise ValueError("not a PNG image")
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def _esc(x) -> str:
    return html.escape(str(x), quote=True)


def _warn_box(title: str, items: Sequence[str], level: str = "h2") -> str:
    lis = "".join(f"<li>{_esc(w)}</li>" for w in items)
    return (
        f'<div class="warnings" role="alert"><{level}>{_esc(title)}</{level}><ul>{lis}</ul></div>'
    )


def _norm(w: str) -> str:
    return " ".join(str(w).split())


def _warning_index(page_warnings, sections) -> dict[str, tuple[int, list[int]]]:
    """Each distinct warning -> (its number, the sections that raised it), in page order."""
    index: dict[str, tuple[int, list[int]]] = {}
    for w in page_warnings:
        index.setdefault(_norm(w), (len(index) + 1, []))
    for i, sec in enumerate(sections):
        for w in sec.warnings:
            n, where = index.setdefault(_norm(w), (len(index) + 1, []))
            if i not in where:
                where.append(i)
    return index


def _warnings_html(index, sections) -> str:
    items = []
    for text, (n, where) in index.items():
        links = ", ".join(f'<a href="#s{i}">{_esc(sections[i].title)}</a>' for i in where)
        items.append(
            f'<li id="w{n}">{_esc(text)}'
            + (f' <span class="where">(in {links})</span>' if links else "")
            + "</li>"
        )
    return (
        f'<div class="warnings" role="alert"><h2>{len(index)} warning(s)</h2>'
        f"<ol>{''.join(items)}</ol></div>"
    )


def _table(caption: str | None, head: str, body: list[str], cls: str = "") -> str:
    # the caption outside the table: a narrow table would squeeze it into a column
    cap = f'<div class="tcap">{_esc(caption)}</div>' if caption else ""
    klass = f' class="{cls}"' if cls else ""
    return f'{cap}<div class="scroll"><table{klass}>{head}' + "".join(body) + "</table></div>"


def _deviation(q: QuantityRow) -> str:
    try:
        v, t, e = float(q.value), float(q.truth), float(q.stderr)
    except (TypeError, ValueError):
        return ""
    if not (math.isfinite(v) and math.isfinite(t) and math.isfinite(e)) or e <= 0:
        return ""
    return f"{(v - t) / e:+.1f} \u03c3"


def _quantities_html(rows: Sequence[QuantityRow]) -> str:
    truths = any(q.truth is not None for q in rows)
    cols = '<colgroup><col class="name"><col class="v"><col class="v">'
    head = "<tr><th>quantity</th><th>value</th><th>&plusmn; stderr</th>"
    if truths:
        cols += '<col class="v"><col class="v">'
        head += "<th>generated truth</th><th>deviation</th>"
    cols += '<col class="u"><col></colgroup>'
    head += "<th>unit</th><th>note</th></tr>"
    body = []
    for q in rows:
        v, s = format_value(q.value, q.stderr)
        cells = (
            f'<td>{_esc(q.name)}</td><td class="num">{_esc(v)}</td><td class="num">{_esc(s)}</td>'
        )
        if truths:
            t = "" if q.truth is None else format_value(q.truth, q.stderr)[0]
            cells += (
                f'<td class="num truth">{_esc(t)}</td>'
                f'<td class="num">{_esc(_deviation(q) if q.truth is not None else "")}</td>'
            )
        cells += f"<td>{_esc(q.unit)}</td><td>{_esc(q.note)}</td>"
        body.append(f"<tr>{cells}</tr>")
    return _table(None, cols + head, body, "quantities")


def _json_script(obj) -> str:
    # "</" would end the script element early; JSON allows "<\/" for it
    return json.dumps(obj, allow_nan=False).replace("</", "<\\/")


def _plot_html(plot: InteractivePlot, pid: str) -> str:
    return (
        f'<figure><canvas class="iplot" data-spec="{pid}" role="img" '
        f'aria-label="{_esc(plot.title)}"></canvas>'
        f"<figcaption>{_esc(plot.title)} (interactive: mouse wheel zooms, drag pans, double "
        f'click resets)</figcaption></figure><script type="application/json" id="{pid}">'
        f"{_json_script(plot.to_dict())}</script>"
    )


def _section_html(sec: Section, idx: int, warn_index=None) -> str:
    mark = ' <span class="synthetic-mark">SYNTHETIC DATA</span>' if sec.synthetic else ""
    cls = ' class="synthetic"' if sec.synthetic else ""
    out = [f'<section id="s{idx}"{cls}><h2>{_esc(sec.title)}{mark}</h2>']
    if sec.synthetic:
        out.append(
            "<p><strong>Synthetic data:</strong> the values below were recovered from data "
            "generated by the toolkit, not measured.</p>"
        )
    if sec.warnings:
        nums = sorted({(warn_index or {}).get(_norm(w), (0, []))[0] for w in sec.warnings} - {0})
        refs = ", ".join(f'<a href="#w{n}">warning {n}</a>' for n in nums)
        out.append(
            f'<div class="warnref" role="note">&#9888; {len(nums)} warning(s) for this '
            f"section, listed at the top of the page: {refs}</div>"
        )
    if sec.alerts:
        out.append(_warn_box(f"{len(sec.alerts)} missing or failed", sec.alerts, level="h3"))
    for p in sec.paragraphs:
        out.append(f"<p>{_esc(p)}</p>")
    if sec.quantities:
        out.append(_quantities_html(sec.quantities))
    for caption, cols, rows in sec.tables:
        head = "<tr>" + "".join(f"<th>{_esc(c)}</th>" for c in cols) + "</tr>"
        body = [
            "<tr>"
            + "".join(
                f'<td class="num">{_esc(format_value(x)[0])}</td>'
                if isinstance(x, float)
                else f"<td>{_esc(x)}</td>"
                for x in r
            )
            + "</tr>"
            for r in rows
        ]
        out.append(_table(caption, head, body))
    for j, plot in enumerate(sec.plots):
        out.append(_plot_html(plot, f"plot-s{idx}-{j}"))
    for caption, png in sec.figures:
        out.append(
            f'<figure><img alt="{_esc(caption)}" src="{png_data_uri(png)}">'
            f"<figcaption>{_esc(caption)}</figcaption></figure>"
        )
    out.append("</section>")
    return "\n".join(out)


def _plot_script() -> str:
    from importlib import resources

    js = resources.files("labframe").joinpath("assets", "iplot.js").read_text(encoding="utf-8")
    return f"<script>{js}</script>"


def build_html(
    title: str,
    sections: Sequence[Section],
    *,
    provenance: Sequence[tuple[str, str]] = (),
    warnings: Sequence[str] = (),
    subtitle: str | None = None,
) -> str:
    """The complete page as a string (UTF-8, no external references).

    Parameters
    ----------
    title : str
    sections : sequence of Section
    provenance : sequence of (key, value)
        Inputs, hashes, software versions, dates.
    warnings : sequence of str
        Page-level warnings. They and every section's warnings are listed in the box at the top,
        each distinct text once (with links to the sections that raised it); a section links to
        its entries.
    subtitle : str, optional
    """
    index = _warning_index(warnings, sections)
    body = [f"<h1>{_esc(title)}</h1>"]
    if subtitle:
        body.append(f"<p>{_esc(subtitle)}</p>")
    if index:
        body.append(_warnings_html(index, sections))
    else:
        body.append('<p class="ok">No warnings.</p>')
    body += [_section_html(s, i, index) for i, s in enumerate(sections)]
    if provenance:
        rows = [f"<tr><th>{_esc(k)}</th><td>{_esc(v)}</td></tr>" for k, v in provenance]
        body.append(
            '<section id="provenance"><h2>Provenance</h2>'
            + _table(None, "", rows, "prov")
            + "</section>"
        )
    now = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    body.append(f"<footer>softgel-toolkit {_esc(toolkit_version())}, generated {now}</footer>")
    if any(s.plots for s in sections):
        body.append(_plot_script())
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{_esc(title)}</title><style>{_CSS}</style></head><body>\n"
        + "\n".join(body)
        + "\n</body></html>\n"
    )


_EXTERNAL = re.compile(
    r"""(?:src|href|action|poster|data)\s*=\s*["']?\s*(?!data:|#)([^"'\s>]+)"""
    r"""|url\(\s*["']?(?!data:)([^"')]+)|@import""",
    re.IGNORECASE,
)


def external_references(page: str) -> list[str]:
    """Every attribute or CSS reference that is not an inline ``data:`` URI or ``#anchor``."""
    return [m.group(0) for m in _EXTERNAL.finditer(page)]


def write_html(path: str | os.PathLike, page: str) -> Path:
    """Write the page atomically; refuses a page with external references."""
    bad = external_references(page)
    if bad:
        raise ValueError(f"the report has external references: {bad[:3]}")
    return atomic_write_text(path, page)


@dataclass(frozen=True)
class RenderResult:
    """Outcome of :func:`render_png`."""

    ok: bool
    returncode: int | None
    png_path: Path
    page_errors: tuple[str, ...]
    stderr: str
    command: tuple[str, ...]

    def report(self) -> str:
        state = "rendered" if self.ok else "FAILED"
        s = f"chromium {state} (rc={self.returncode}) -> {self.png_path}"
        if self.page_errors:
            s += "\npage errors:\n  " + "\n  ".join(self.page_errors)
        if not self.ok:
            s += "\nstderr tail:\n" + self.stderr[-2000:]
        return s


_PAGE_ERROR = re.compile(r"CONSOLE|net::ERR|Failed to load|Uncaught|Refused to", re.IGNORECASE)


def render_png(
    html_path: str | os.PathLike,
    png_path: str | os.PathLike,
    *,
    chromium: str | None = None,
    window_size: tuple[int, int] = (1200, 1800),
    timeout_s: float = 90.0,
) -> RenderResult:
    """Render an HTML file to PNG with headless Chromium (no network, fresh profile).

    Parameters
    ----------
    html_path, png_path : path
    chromium : str, optional
        Browser binary (default: ``chromium`` / ``chromium-browser`` / ``google-chrome`` on PATH).
    window_size : (width, height) in px
    timeout_s : float

    Returns
    -------
    RenderResult
        ``ok`` is True when Chromium exited 0, wrote a PNG, logged no page errors (console
        messages, failed loads) and the page has no external references.
    """
    exe = chromium or next(
        (p for n in ("chromium", "chromium-browser", "google-chrome") if (p := shutil.which(n))),
        None,
    )
    png = Path(png_path).resolve()
    if exe is None:
        return RenderResult(False, None, png, ("no Chromium binary found",), "", ())
    src = Path(html_path).resolve()
    with tempfile.TemporaryDirectory(prefix="chromium-profile-") as profile:
        cmd = (
            exe,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--disable-extensions",
            "--disable-dev-shm-usage",
            "--hide-scrollbars",
            "--enable-logging=stderr",
            "--v=0",
            f"--user-data-dir={profile}",
            f"--screenshot={png}",
            f"--window-size={window_size[0]},{window_size[1]}",
            src.as_uri(),
        )
        if png.exists():
            png.unlink()
        try:
            proc = subprocess.run(
                cmd, capture_output=True, text=True, timeout=timeout_s, check=False
            )
        except subprocess.TimeoutExpired as exc:
            err = (
                exc.stderr.decode(errors="replace")
                if isinstance(exc.stderr, bytes)
                else str(exc.stderr or "")
            )
            return RenderResult(False, None, png, (f"timed out after {timeout_s} s",), err, cmd)
    errors = tuple(ln.strip() for ln in proc.stderr.splitlines() if _PAGE_ERROR.search(ln))
    # Chromium does not log a missing image; a page meant to be self-contained must have none
    errors += tuple(
        f"external reference: {ref}"
        for ref in external_references(src.read_text(encoding="utf-8", errors="replace"))
    )
    wrote = png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ok = proc.returncode == 0 and wrote and not errors
    if not wrote:
        errors = errors + ("no PNG written",)
    return RenderResult(ok, proc.returncode, png, errors, proc.stderr, cmd)


_PROBE_HEAD = (
    "<script>window.__probeErrors=[];window.addEventListener('error',function(e){"
    "window.__probeErrors.push(String(e.message));});</script>"
)
_PROBE_TAIL = (
    "<script>(function(){var out={};try{out.result=(function(){{SCRIPT}})();}catch(e){"
    "window.__probeErrors.push('probe: '+e.message);}"
    "var d=document.documentElement;out.scrollWidth=d.scrollWidth;out.clientWidth=d.clientWidth;"
    "out.innerWidth=window.innerWidth;out.errors=window.__probeErrors;"
    "var p=document.createElement('pre');p.id='__probe';p.textContent=JSON.stringify(out);"
    "document.body.appendChild(p);})();</script>"
)


def probe_page(
    html_path: str | os.PathLike,
    *,
    script: str = "",
    chromium: str | None = None,
    window_size: tuple[int, int] = (1400, 900),
    timeout_s: float = 90.0,
) -> dict:
    """Load a page in headless Chromium and measure it (for tests: overflow, script errors).

    A copy of the page gets a probe: an error listener before everything else, and at the end
    of the body a script that runs ``script`` (the body of a JavaScript function; its return
    value is kept) and records the page's widths. The DOM is read back with ``--dump-dom``.

    Returns
    -------
    dict
        ``scrollWidth``, ``clientWidth``, ``innerWidth`` (px), ``errors`` (uncaught script
        errors), ``result`` (what ``script`` returned).

    Raises
    ------
    RuntimeError
        No Chromium, or it wrote no probe result.
    """
    exe = chromium or next(
        (p for n in ("chromium", "chromium-browser", "google-chrome") if (p := shutil.which(n))),
        None,
    )
    if exe is None:
        raise RuntimeError("no Chromium binary found")
    page = Path(html_path).read_text(encoding="utf-8")
    page = page.replace("<head>", "<head>" + _PROBE_HEAD, 1)
    page = page.replace("</body>", _PROBE_TAIL.replace("{SCRIPT}", script) + "</body>", 1)
    with tempfile.TemporaryDirectory(prefix="chromium-probe-") as tmp:
        src = Path(tmp) / "page.html"
        src.write_text(page, encoding="utf-8")
        cmd = (
            exe,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-extensions",
            "--disable-dev-shm-usage",
            "--hide-scrollbars",
            f"--user-data-dir={Path(tmp) / 'profile'}",
            f"--window-size={window_size[0]},{window_size[1]}",
            "--dump-dom",
            src.as_uri(),
        )
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, check=False)
    m = re.search(r'<pre id="__probe">(.*?)</pre>', proc.stdout, re.DOTALL)
    if m is None:
        raise RuntimeError(
            f"chromium gave no probe result (rc={proc.returncode}): {proc.stderr[-800:]}"
        )
    return json.loads(html.unescape(m.group(1)))
