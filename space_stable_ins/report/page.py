"""A report page as data (inputs, verdicts, sections with tables and figures) and its self-contained HTML.

Every table column has a label and a unit; a column without a unit is
unitless by design (a name, a yes/no, a count, a ratio) and says so in its
header cell (class ``unitless``); only the generic page of an unknown study
kind can have a column whose unit is not known (class ``unit-unknown``).
Figures are embedded as base64 PNG data URIs with a caption that says what
they show.  The layout fits a 1,400-px window.
"""

from __future__ import annotations

import base64
import datetime
import html
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


class ReportError(ValueError):
    """The input of a report is missing or malformed; the message names it."""


@dataclass(frozen=True)
class Column:
    key: str
    label: str
    unit: str | None = ""        # "" = unitless by design; None = not known (a generic page's unknown key)
    scale: float = 1.0           # shown value = scale x stored value (fractions as %)
    fmt: str = ",.4g"
    missing: str = "–"           # shown for None / NaN
    text: bool = False           # a text column: left-aligned, wraps (numbers never wrap)

    def header(self) -> str:
        if self.unit is None:
            return f'<th class="unit-unknown">{html.escape(self.label)}</th>'
        unit = f" [{html.escape(self.unit)}]" if self.unit else ""
        classes = " ".join(c for c, on in (("unitless", not self.unit), ("text", self.text)) if on)
        cls = f' class="{classes}"' if classes else ""
        return f"<th{cls}>{html.escape(self.label)}{unit}</th>"

    def cell(self, value: object) -> str:
        cls = ' class="text"' if self.text else ""
        return f"<td{cls}>{html.escape(format_value(value, self.scale, self.fmt, self.missing))}</td>"


@dataclass
class Table:
    columns: list[Column]
    rows: list[dict[str, Any]]
    caption: str = ""


@dataclass
class Figure:
    path: Path
    caption: str


@dataclass
class Section:
    title: str
    text: list[str] = field(default_factory=list)   # paragraphs
    table: Table | None = None
    figures: list[Figure] = field(default_factory=list)


@dataclass
class Page:
    kind: str
    title: str
    source: str
    lead: str = ""                                  # what the page answers, one sentence
    inputs: list[tuple[str, str]] = field(default_factory=list)  # (label, value text with its unit)
    verdicts: list[tuple[bool | None, str]] = field(default_factory=list)  # (ok: True / False / None, text)
    sections: list[Section] = field(default_factory=list)

    @property
    def tables(self) -> list[Table]:
        return [s.table for s in self.sections if s.table is not None]

    @property
    def images(self) -> list[Path]:
        return [f.path for s in self.sections for f in s.figures]


def format_value(v: object, scale: float = 1.0, fmt: str = ",.4g", missing: str = "–") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return missing
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, float)):
        v = v * scale
        if isinstance(v, float) and math.isinf(v):
            return "∞" if v > 0 else "−∞"
        return format(v, fmt).replace("-", "−")
    if isinstance(v, (list, tuple)):
        return ", ".join(format_value(x, scale, fmt, missing) for x in v)
    return str(v)


def png_data_uri(path: str | Path) -> str:
    data = Path(path).read_bytes()
    if not data.startswith(PNG_SIGNATURE):
        raise ReportError(f"{path} is not a PNG file")
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


CSS = """body{font-family:sans-serif;margin:16px auto;max-width:1340px;padding:0 16px;color:#222;line-height:1.4}
h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:0.4em 0 0.4em 0;font-size:13px;max-width:100%}
th,td{border:1px solid #bbb;padding:2px 6px;text-align:right;vertical-align:top}
th{background:#eee;font-weight:600}td:first-child,th:first-child{text-align:left}
td{white-space:nowrap}td.text{white-space:normal;min-width:12em}td.text,th.text{text-align:left}
table.inputs td,table.inputs th{text-align:left}
.caption{color:#444;font-size:13px;margin:0 0 1.2em 0;max-width:1100px}
figure{margin:1em 0}img{max-width:100%;height:auto;display:block}
figcaption{color:#444;font-size:13px;max-width:1100px;margin-top:4px}
.verdict{border-left:5px solid #999;background:#f6f6f6;padding:6px 10px;margin:6px 0;max-width:1200px}
.verdict.ok{border-color:#2a7}.verdict.fail{border-color:#c33}
.meta{color:#666;font-size:12px}p{max-width:1200px}"""


def _table_html(table, cls=""):
    head = "".join(c.header() for c in table.columns)
    body = "\n".join("<tr>" + "".join(c.cell(r.get(c.key)) for c in table.columns) + "</tr>" for r in table.rows)
    cls = f' class="{cls}"' if cls else ""
    out = f"<table{cls}>\n<thead><tr>{head}</tr></thead>\n<tbody>\n{body}\n</tbody>\n</table>"
    if table.caption:
        out += f'\n<p class="caption">{html.escape(table.caption)}</p>'
    return out


INPUT_COLUMNS = (Column("label", "input"), Column("value", "value (with its unit)", text=True))


def render(page: Page) -> str:
    """The page as one HTML document: no script, no external reference."""
    parts = [f"<h1>{html.escape(page.title)}</h1>"]
    if page.lead:
        parts.append(f"<p>{html.escape(page.lead)}</p>")
    if page.inputs:
        parts.append("<h2>Inputs</h2>")
        parts.append(_table_html(Table(list(INPUT_COLUMNS),
                                       [{"label": k, "value": v} for k, v in page.inputs]), "inputs"))
    if page.verdicts:
        parts.append("<h2>Verdict</h2>")
        for ok, text in page.verdicts:
            # a verdict None (no verdict) gets the default
            cls = {True: " ok", False: " fail"}.get(ok, "")  # type: ignore[arg-type]
            parts.append(f'<div class="verdict{cls}">{html.escape(text)}</div>')
    for s in page.sections:
        parts.append(f"<h2>{html.escape(s.title)}</h2>")
        parts += [f"<p>{html.escape(t)}</p>" for t in s.text]
        if s.table is not None and s.table.rows:
            parts.append(_table_html(s.table))
        for f in s.figures:
            parts.append(f'<figure><img alt="{html.escape(Path(f.path).name)}" src="{png_data_uri(f.path)}">'
                         f"<figcaption>{html.escape(f.caption)}</figcaption></figure>")
    parts.append(f'<p class="meta">space_stable_ins report ({html.escape(page.kind)}) from '
                 f"{html.escape(page.source)}, written {datetime.datetime.now().isoformat(timespec='seconds')}</p>")
    body = "\n".join(parts)
    return (f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
            f'<meta name="viewport" content="width=device-width">\n'
            f"<title>{html.escape(page.title)}</title>\n<style>{CSS}</style>\n</head>\n<body>\n{body}\n"
            f"</body>\n</html>\n")
