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
    "QuantityRow",
    "RenderResult",
    "Section",
    "build_html",
    "external_references",
    "format_value",
    "png_data_uri",
    "render_png",
    "write_html",
]


@dataclass(frozen=True)
class QuantityRow:
    """One row of a quantity table: ``name = value +- stderr unit`` and a note."""

    name: str
    value: float | str | None
    stderr: float | None = None
    unit: str = ""
    note: str = ""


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
    """

    title: str
    quantities: list[QuantityRow] = field(default_factory=list)
    figures: list[tuple[str, bytes | str | os.PathLike]] = field(default_factory=list)
    tables: list[tuple[str, Sequence[str], Sequence[Sequence]]] = field(default_factory=list)
    paragraphs: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


_CSS = """
body{font-family:-apple-system,'Segoe UI',Helvetica,Arial,sans-serif;margin:2em auto;
max-width:1100px;color:#222;line-height:1.4;padding:0 1em}
h1{font-size:1.6em;border-bottom:2px solid #446;padding-bottom:.2em}
h2{font-size:1.25em;margin-top:1.8em;color:#335}
table{border-collapse:collapse;margin:.6em 0}
th,td{border:1px solid #bbb;padding:.25em .6em;text-align:left;vertical-align:top}
th{background:#eef}
td.num{text-align:right;font-family:Menlo,Consolas,monospace;white-space:nowrap}
.warnings{background:#fff3cd;border:2px solid #e0a800;padding:.6em 1em;margin:1em 0}
.warnings h2,.warnings h3{margin:.2em 0;color:#8a5a00}
.ok{background:#e8f5e9;border:1px solid #7cb342;padding:.4em 1em}
figure{margin:1em 0}
figure img{max-width:100%;border:1px solid #ddd}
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


def _section_html(sec: Section, idx: int) -> str:
    out = [f'<section id="s{idx}"><h2>{_esc(sec.title)}</h2>']
    if sec.warnings:
        out.append(_warn_box("Warnings", sec.warnings, "h3"))
    for p in sec.paragraphs:
        out.append(f"<p>{_esc(p)}</p>")
    if sec.quantities:
        out.append(
            '<table class="quantities"><tr><th>quantity</th><th>value</th><th>&plusmn; '
            "stderr</th><th>unit</th><th>note</th></tr>"
        )
        for q in sec.quantities:
            v, s = format_value(q.value, q.stderr)
            out.append(
                f'<tr><td>{_esc(q.name)}</td><td class="num">{_esc(v)}</td>'
                f'<td class="num">{_esc(s)}</td><td>{_esc(q.unit)}</td>'
                f"<td>{_esc(q.note)}</td></tr>"
            )
        out.append("</table>")
    for caption, cols, rows in sec.tables:
        out.append(
            f"<table><caption>{_esc(caption)}</caption><tr>"
            + "".join(f"<th>{_esc(c)}</th>" for c in cols)
            + "</tr>"
        )
        for r in rows:
            out.append(
                "<tr>"
                + "".join(
                    f'<td class="num">{_esc(format_value(x)[0])}</td>'
                    if isinstance(x, float)
                    else f"<td>{_esc(x)}</td>"
                    for x in r
                )
                + "</tr>"
            )
        out.append("</table>")
    for caption, png in sec.figures:
        out.append(
            f'<figure><img alt="{_esc(caption)}" src="{png_data_uri(png)}">'
            f"<figcaption>{_esc(caption)}</figcaption></figure>"
        )
    out.append("</section>")
    return "\n".join(out)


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
        Page-level warnings; every section's warnings are repeated in the top box too.
    subtitle : str, optional
    """
    all_warn = list(warnings) + [f"{s.title}: {w}" for s in sections for w in s.warnings]
    body = [f"<h1>{_esc(title)}</h1>"]
    if subtitle:
        body.append(f"<p>{_esc(subtitle)}</p>")
    if all_warn:
        body.append(_warn_box(f"{len(all_warn)} warning(s)", all_warn))
    else:
        body.append('<p class="ok">No warnings.</p>')
    body += [_section_html(s, i) for i, s in enumerate(sections)]
    if provenance:
        body.append('<section id="provenance"><h2>Provenance</h2><table class="prov">')
        body += [f"<tr><th>{_esc(k)}</th><td>{_esc(v)}</td></tr>" for k, v in provenance]
        body.append("</table></section>")
    now = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    body.append(f"<footer>softgel-toolkit {_esc(toolkit_version())}, generated {now}</footer>")
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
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
