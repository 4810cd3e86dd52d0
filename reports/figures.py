"""Matplotlib with deterministic bytes, for figures inlined into HTML reports.

SVG output is made reproducible by a fixed ``svg.hashsalt`` (element ids) and no
``Date`` metadata; PNG output drops the ``Software`` tag. The same data therefore
gives the same report bytes, run after run.
"""

from __future__ import annotations

import base64
import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

plt.rcParams.update(
    {
        "svg.hashsalt": "ridehail-rebalancing",
        "svg.fonttype": "none",  # keep text as text: smaller, searchable
        "font.family": "DejaVu Sans",
        "font.size": 8,
        "axes.spines.top": False,
        "axes.spines.right": False,
        "figure.dpi": 100,
        "savefig.bbox": "tight",
    }
)

PAPER_COLOR = "#9a9a9a"
OURS_COLOR = "#1f5f99"


def new_figure(figsize=(6, 4), nrows=1, ncols=1, **kw):
    return plt.subplots(nrows, ncols, figsize=figsize, **kw)


def svg_text(fig) -> str:
    """The figure as an SVG document string (without the XML prolog), then closed."""
    buf = io.StringIO()
    fig.savefig(buf, format="svg", metadata={"Date": None, "Creator": None})
    plt.close(fig)
    text = buf.getvalue()
    start = text.find("<svg")
    return text[start:]


def save_svg(fig, path: str | Path) -> None:
    Path(path).write_text(svg_text(fig))


def png_data_uri(fig, dpi: int = 110) -> str:
    """The figure as a base64 PNG data URI (for dense plots where SVG would be huge), then closed."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")
