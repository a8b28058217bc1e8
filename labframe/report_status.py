"""The "missing and failed" block every report puts first: what the page does not show, and why.

A report built from the folders at hand must say what is absent -- a stage that failed, was
skipped or interrupted, a section with no input -- instead of rendering without it. The block
is a :class:`~labframe.htmlreport.Section` whose items are its alerts, shown in a highlighted
box inside the section.
"""

from __future__ import annotations

from collections.abc import Sequence

from labframe.htmlreport import Section

__all__ = ["STATUS_TITLE", "status_section"]

STATUS_TITLE = "Missing and failed stages / sections"


def status_section(items: Sequence[str], *, complete_note: str = "") -> Section:
    """The block listing ``items`` (one line each: what is missing or failed, and why).

    With no items it says so in a paragraph (``complete_note`` or a default line), so that a
    reader can tell "nothing is missing" from "the check was not made".
    """
    sec = Section(STATUS_TITLE)
    sec.alerts = [str(i) for i in items]
    if not sec.alerts:
        sec.paragraphs.append(complete_note or "Nothing is missing: every section has its input.")
    else:
        sec.paragraphs.append(
            f"{len(sec.alerts)} stage(s) or section(s) are missing or failed; the page "
            "shows only what the inputs hold."
        )
    return sec
