"""Render a report to one self-contained HTML file (Jinja2, autoescaping on)."""

from __future__ import annotations

import math
from pathlib import Path

import jinja2

from fcls_cli.errors import UsageError
from fcls_cli.health import TREND_MIN_REVERSALS
from fcls_cli.metrics import CORNER_JUMP, MIN_POST
from fcls_cli.replay import STOP_TOLERANCE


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


def fmt_ci(pair, digits=3):
    """A confidence interval ``[lo, hi]``, or empty where there is none."""
    if not pair or pair[0] is None or pair[1] is None:
        return ""

    def end(x):  # an end over a zero median (a ratio's) is unbounded: shown so, not "—"
        if isinstance(x, float) and math.isinf(x):
            return "∞" if x > 0 else "−∞"
        return fmt(x, digits)

    return f"[{end(pair[0])}, {end(pair[1])}]"


def fmt_spread(lo, hi, digits=3):
    """``q25–q75``, or one ``—`` where the spread is missing."""
    if lo is None or hi is None:
        return "—"
    return f"{fmt(lo, digits)}–{fmt(hi, digits)}"


def percent(value, digits=3):
    """A fraction as a percentage, ``—`` where missing."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—" if value is None else fmt(value)
    return f"{100 * value:.{digits}g} %"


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
    env.filters["ci"] = fmt_ci
    env.filters["spread"] = fmt_spread
    env.filters["percent"] = percent
    return env


def render(report, templates=TEMPLATES):
    """The report as HTML text."""
    return environment(templates).get_template("report.html.j2").render(
        report=report, corner_jump=CORNER_JUMP, min_post=MIN_POST,
        stop_tolerance=STOP_TOLERANCE, trend_min_reversals=TREND_MIN_REVERSALS)
