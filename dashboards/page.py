"""Render an `orchestrator.aggregate.Report` as one self-contained HTML page.

Everything is inline (styles, tables, figures as PNG data URIs); there are no scripts and no
network requests, so the page opens from disk and can be regenerated while a grid runs.
"""

from __future__ import annotations

import base64
import re
from html import escape

STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1500px; padding: 0 1em; color: #222; }
h1 { margin-bottom: 0.2em; } h2 { border-bottom: 2px solid #ccc; padding-bottom: 0.2em; margin-top: 2em; }
nav a { margin-right: 1em; }
table.report, table.meta { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
table.report th, table.report td, table.meta th, table.meta td { border: 1px solid #ddd; padding: 0.25em 0.4em; text-align: center; }
table.meta th, table.meta td { text-align: left; } table.meta th { background: #f4f4f4; }
table.report thead th { background: #f4f4f4; }
table.report tbody th { text-align: left; background: #fafafa; }
.caption, figcaption { color: #555; font-size: 0.85em; max-width: 70em; }
.notes li { color: #8a4b00; }
.scroll { overflow-x: auto; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #eee; }
pre { background: #f6f6f6; padding: 0.6em; overflow-x: auto; }
"""


def render_page(report) -> str:
    grid = report.metadata.get("grid", "")
    sections = [("run", "Run", _run_section(report))] + [
        (_slug(title), title, "\n".join(_item(item) for item in items)) for title, items in report.sections
    ]
    nav = " ".join(f'<a href="#{slug}">{escape(title)}</a>' for slug, title, _ in sections)
    body = "\n".join(f'<section id="{slug}"><h2>{escape(title)}</h2>\n{html}</section>' for slug, title, html in sections)
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><link rel="icon" href="data:,">
<title>nerfloc results: {escape(grid)}</title><style>{STYLE}</style></head>
<body><h1>nerfloc results</h1><p>{escape(grid)}</p><nav>{nav}</nav>
{body}
</body></html>
"""


def _run_section(report) -> str:
    rows = "".join(f"<tr><th>{escape(k)}</th><td>{escape(v)}</td></tr>" for k, v in report.metadata.items())
    notes = "".join(f"<li>{escape(note)}</li>" for note in report.notes)
    grid = f"<details><summary>grid.yaml</summary><pre>{escape(report.grid_text)}</pre></details>" if report.grid_text else ""
    return f'<table class="meta" id="metadata">{rows}</table>\n<ul class="notes" id="notes">{notes}</ul>\n{grid}'


def _item(item) -> str:
    if hasattr(item, "to_html"):
        return (f'<div class="table" id="table-{item.name}"><h3>{escape(item.title)}</h3>'
                f'<div class="scroll">{item.to_html()}</div><p class="caption">{escape(item.caption)}</p></div>')
    data = base64.b64encode(item.png).decode()
    return (f'<figure id="figure-{item.name}"><h3>{escape(item.title)}</h3>'
            f'<img alt="{escape(item.title)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{escape(item.caption)}</figcaption></figure>")


def _slug(title: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", title.lower()).strip("-")
