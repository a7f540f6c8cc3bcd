"""The page's HTML: sections with a table of contents, tables whose missing figures say so, images beside
the page. No script and nothing fetched: it reads the same from file:// on a laptop without network."""
from __future__ import annotations

import html
import math
from dataclasses import dataclass, field

from schemas.report import NOT_MEASURED, NOT_RUN, SECTIONS


class Html(str):
    """Markup, put into the page as it is; any other string is escaped."""


def escape(value) -> Html:
    return value if isinstance(value, Html) else Html(html.escape(str(value)))


def missing(what: str = NOT_MEASURED) -> Html:
    return Html(f'<span class="missing">{html.escape(what)}</span>')


def dash() -> Html:
    """A cell with no figure by its nature (the paper reports none; the row has no such column)."""
    return Html('<span class="paper">—</span>')


def number(value, fmt: str = "{:.3f}") -> Html:
    """A figure as the page shows it: "not measured" where the artifact holds none (never blank, never 0)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return missing()
    return Html(fmt.format(value))


def percent(value, digits: int = 1) -> Html:
    return number(None if value is None else 100 * value, f"{{:.{digits}f}} %")


def table(header: list, rows: list[list], caption: str = "") -> Html:
    head = "".join(f"<th>{escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{escape(cell)}</td>" for cell in row) + "</tr>" for row in rows)
    cap = f"<caption>{escape(caption)}</caption>" if caption else ""
    return Html(f'<table>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>')


def paragraph(text) -> Html:
    return Html(f"<p>{escape(text)}</p>")


def heading(text) -> Html:
    return Html(f"<h3>{escape(text)}</h3>")


def image(src: str | None, caption: str) -> Html:
    """An image beside the page (a path relative to it); "not measured" when there is none to show."""
    if src is None:
        return Html(f"<figure>{missing()}<figcaption>{escape(caption)}</figcaption></figure>")
    return Html(f'<figure><a href="{html.escape(src)}"><img src="{html.escape(src)}" alt="{html.escape(caption)}">'
                f"</a><figcaption>{escape(caption)}</figcaption></figure>")


def gallery(images: list[tuple[str, str]]) -> Html:
    """(src, caption) pairs side by side; "not measured" when the upstream stage wrote none."""
    if not images:
        return paragraph(missing())
    return Html('<div class="gallery">' + "".join(image(src, caption) for src, caption in images) + "</div>")


def link(href: str, text) -> Html:
    return Html(f'<a href="{html.escape(href)}">{escape(text)}</a>')


def links(items: list[tuple[str, str]]) -> Html:
    return Html("<ul>" + "".join(f"<li>{link(href, text)}</li>" for href, text in items) + "</ul>")


@dataclass
class Section:
    """One part of the page (an anchor of schemas.report.SECTIONS) and its markup in order."""

    anchor: str
    parts: list[Html] = field(default_factory=list)
    ran: bool = True

    @property
    def title(self) -> str:
        return SECTIONS[self.anchor]

    def add(self, *parts: Html) -> Section:
        self.parts.extend(parts)
        return self


def not_run(stages: list[str]) -> Html:
    return paragraph(Html(f"{missing(NOT_RUN)}: {html.escape(', '.join(stages))} not in this run's DAG"))


def not_run_section(anchor: str, stages: list[str]) -> Section:
    """The section of stages the DAG does not hold."""
    return Section(anchor, [not_run(stages)], ran=False)


STYLE = """
body { font: 15px/1.45 system-ui, sans-serif; margin: 0 auto; max-width: 1180px; padding: 0 1.2em 3em; color: #222; }
h1 { margin-top: 0.8em; } h2 { border-bottom: 2px solid #ccc; margin-top: 2em; padding-bottom: 0.2em; }
nav ol { columns: 2; } table { border-collapse: collapse; margin: 0.6em 0 1.2em; font-size: 14px; }
caption { text-align: left; font-weight: 600; padding-bottom: 0.3em; }
th, td { border: 1px solid #ddd; padding: 0.25em 0.6em; text-align: left; vertical-align: top; }
th { background: #f3f3f3; } tbody tr:nth-child(even) { background: #fafafa; }
td:not(:first-child) { font-variant-numeric: tabular-nums; }
.missing { color: #a33; font-style: italic; } .paper { color: #555; }
figure { display: inline-block; margin: 0.4em 0.8em 0.8em 0; vertical-align: top; max-width: 100%; }
figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: 13px; color: #555; max-width: 560px; }
.gallery figure img { max-height: 260px; } .wide img { width: 100%; }
code { background: #f3f3f3; padding: 0 0.2em; }
"""


def render(title: str, intro: list[Html], sections: list[Section]) -> str:
    toc = "".join(f'<li><a href="#{s.anchor}">{escape(s.title)}</a>{"" if s.ran else " (" + NOT_RUN + ")"}</li>'
                  for s in sections)
    body = "".join(f'<section id="{s.anchor}"><h2>{escape(s.title)}</h2>{"".join(s.parts)}</section>'
                   for s in sections)
    return ("<!DOCTYPE html>\n"
            f'<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width">'
            f"<title>{escape(title)}</title><style>{STYLE}</style></head><body>"
            f"<h1>{escape(title)}</h1>{''.join(intro)}<nav><h2>Contents</h2><ol>{toc}</ol></nav>{body}"
            "</body></html>\n")
