"""A self-contained HTML report: ordered sections with stable ids, figures embedded as base64
PNG, rendered through autoescaped jinja2 templates (the MNE-Python Report's design).

Nothing in the file refers to the network: no scripts, fonts or images are fetched.
"""

from __future__ import annotations

import base64
import datetime as dt
import io
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import jinja2
from markupsafe import Markup

__all__ = ["Cell", "Report", "Row", "Section", "fmt", "png_base64"]

_ID = re.compile(r"^[a-z][a-z0-9-]*$")


@cache
def _env() -> jinja2.Environment:
    return jinja2.Environment(loader=jinja2.PackageLoader("processing.report", "templates"),
                              autoescape=True, undefined=jinja2.StrictUndefined,
                              trim_blocks=False, lstrip_blocks=False)


def render(template: str, **context: Any) -> Markup:
    """Render one template (autoescaped) into markup."""
    return Markup(_env().get_template(template).render(**context))


def fmt(value: Any, digits: int = 3) -> str:
    """A number as the report shows it: ``digits`` significant figures; None is a dash."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if value == 0:
            return "0"
        return f"{value:.{digits}g}" if abs(value) < 10 ** digits else f"{value:.0f}"
    return str(value)


def png_base64(fig: Any, dpi: int = 80) -> tuple[str, int, int]:
    """A matplotlib figure as base64 PNG with its size in pixels; the figure is closed."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    w, h = (round(x * dpi) for x in fig.get_size_inches())
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii"), w, h


@dataclass(frozen=True)
class Cell:
    """A table cell; numeric cells carry their exact value in ``data-value``."""

    text: str
    num: bool = False
    value: str = ""
    key: str = ""

    @staticmethod
    def of(value: Any, key: str = "", digits: int = 3) -> Cell:
        if isinstance(value, bool) or value is None or not isinstance(value, int | float):
            return Cell(fmt(value))
        return Cell(fmt(value, digits), True, repr(value), key)


@dataclass(frozen=True)
class Row:
    cells: Sequence[Cell]
    cls: str = ""


@dataclass
class Section:
    """One titled section of the report; ``id`` is its stable DOM id."""

    id: str
    title: str
    parts: list[Markup] = field(default_factory=list)

    @property
    def html(self) -> Markup:
        return Markup("\n").join(self.parts)


class Report:
    """An ordered list of sections, saved as one HTML file.

    Parameters
    ----------
    title
        Shown at the top and in the browser's title bar.
    software
        Name and version of what wrote it.
    """

    def __init__(self, title: str, software: str) -> None:
        self.title = title
        self.software = software
        self.sections: list[Section] = []
        self._ids: set[str] = set()

    def section(self, id_: str, title: str) -> Section:
        """The section ``id_``, added at the end when new (ids: lowercase, digits, dashes)."""
        for s in self.sections:
            if s.id == id_:
                return s
        if not _ID.match(id_):
            raise ValueError(f"section id {id_!r} must be lowercase letters, digits and "
                             "dashes, starting with a letter")
        s = Section(id_, title)
        self.sections.append(s)
        self._ids.add(id_)
        return s

    def add_text(self, section: Section, text: str, *, cls: str = "", id_: str = "") -> None:
        """A paragraph of plain text (escaped)."""
        section.parts.append(render("paragraph.html.jinja", text=text, cls=cls, id=id_))

    def add_table(self, section: Section, header: Sequence[str], rows: Sequence[Row], *,
                  id_: str = "") -> None:
        """A table; numeric cells keep their exact value in ``data-value``."""
        section.parts.append(render("table.html.jinja", header=header, rows=rows, id=id_))

    def add_figure(self, section: Section, fig: Any, title: str, *, id_: str,
                   caption: str = "", dpi: int = 80) -> None:
        """A matplotlib figure as an embedded PNG; the figure is closed."""
        self.add_png(section, *png_base64(fig, dpi), title, id_=id_, caption=caption)

    def add_png(self, section: Section, data: str, width: int, height: int, title: str, *,
                id_: str, caption: str = "") -> None:
        """An already rendered PNG (base64) as a figure."""
        section.parts.append(render("figure.html.jinja", id=id_, title=title, caption=caption,
                                    data=data, width=width, height=height))

    def html(self) -> str:
        """The whole document."""
        now = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
        return str(render("report.html.jinja", title=self.title, software=self.software,
                          written_utc=now, sections=self.sections))

    def save(self, path: str | Path, *, overwrite: bool = True) -> Path:
        """Write the report; refuses to overwrite when ``overwrite`` is False."""
        p = Path(path)
        if p.exists() and not overwrite:
            raise FileExistsError(f"{p} exists; give another output folder")
        p.write_text(self.html(), encoding="utf-8")
        return p
