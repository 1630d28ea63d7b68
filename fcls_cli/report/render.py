"""Render a report to one self-contained HTML file (Jinja2, autoescaping on)."""

from __future__ import annotations

import math
from pathlib import Path

import jinja2

from fcls_cli.errors import UsageError


def _templates():
    """The Jinja2 templates: ``fcls_cli/templates/`` in an installed wheel, else the
    checkout's top-level ``templates/`` (an editable install runs from the checkout)."""
    package = Path(__file__).resolve().parents[1]
    for candidate in (package / "templates", package.parent / "templates"):
        if (candidate / "report.html.j2").is_file():
            return candidate
    return package / "templates"  # missing: environment() says so


TEMPLATES = _templates()


def fmt(value, digits=3):
    """Number formatting for tables: ``—`` for missing values."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    if isinstance(value, int | float):
        return f"{value:.{digits}g}"
    return str(value)


def environment(templates=TEMPLATES):
    """The Jinja2 environment of the report templates."""
    if not (Path(templates) / "report.html.j2").is_file():
        raise UsageError(f"{templates}: report templates not found")
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(templates)),
                             autoescape=jinja2.select_autoescape(default=True,
                                                                 default_for_string=True),
                             undefined=jinja2.StrictUndefined, trim_blocks=True,
                             lstrip_blocks=True)
    env.filters["fmt"] = fmt
    return env


def render(report, templates=TEMPLATES):
    """The report as HTML text."""
    return environment(templates).get_template("report.html.j2").render(report=report)
