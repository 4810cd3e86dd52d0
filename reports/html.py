"""Rendering self-contained HTML reports with jinja2.

Reports are single files: figures are inline SVG or base64 PNG, the style sheet is
inline, nothing refers to the network. Templates live in ``reports/templates``.
"""

from __future__ import annotations

import math
from pathlib import Path

import jinja2
from markupsafe import Markup

TEMPLATES = Path(__file__).with_name("templates")


def fmt_num(x, digits: int = 2) -> str:
    """A number for a table cell: thousands separators, fixed decimals, '–' for missing."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    if isinstance(x, float) and math.isinf(x):
        return "∞"
    if isinstance(x, (int,)) and not isinstance(x, bool):
        return f"{x:,}"
    return f"{x:,.{digits}f}"


def fmt_p(x) -> str:
    """A p-value: three significant figures, '<0.001' below."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return "<0.001" if x < 0.001 else f"{x:.3g}"


_env = jinja2.Environment(
    loader=jinja2.FileSystemLoader(TEMPLATES),
    autoescape=jinja2.select_autoescape(["html", "j2"]),
    undefined=jinja2.StrictUndefined,
    trim_blocks=True,
    lstrip_blocks=True,
)
_env.filters["num"] = fmt_num
_env.filters["pval"] = fmt_p


def inline_svg(svg: str) -> Markup:
    """Mark figure SVG text as safe to inline (it comes from our own matplotlib)."""
    return Markup(svg)


def render(template: str, **context) -> str:
    return _env.get_template(template).render(**context)
