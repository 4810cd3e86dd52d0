"""Point labels of the results report's scatter (reports/report_results.place_labels) do not overlap."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

from reports.figures import new_figure  # noqa: E402
from reports.report_results import place_labels  # noqa: E402


def _boxes(ax):
    fig = ax.figure
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    return [t.get_window_extent(renderer) for t in ax.texts]


# PPO, PPO(10) and MaxWeight close together (where the comparison matters), far ones setting the scale
LABELS = [("PPO", 10_391.0, 0.074), ("PPO(10)", 10_400.0, 0.070), ("MaxWeight", 10_450.0, 0.072),
          ("PPO(1)", 10_380.0, 0.069), ("None", 0.0, 181.0), ("Proportional", 50_000.0, 0.45)]


def test_labels_of_points_that_nearly_coincide_do_not_overlap():
    labels = LABELS
    fig, ax = new_figure(figsize=(5.5, 4))
    for _, x, y in labels:
        ax.plot([x], [y], "o")
    ax.set_yscale("log")
    place_labels(ax, labels, fontsize=6)
    boxes = _boxes(ax)
    assert len(boxes) == len(labels)
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            assert not a.overlaps(b), (a, b)


def test_without_placement_the_same_labels_would_overlap():
    """The check above can fail: the labels at one fixed offset, as before, do overlap."""
    fig, ax = new_figure(figsize=(5.5, 4))
    for name, x, y in LABELS:
        ax.plot([x], [y], "o")
        ax.annotate(name, (x, y), textcoords="offset points", xytext=(4, 3), fontsize=6)
    ax.set_yscale("log")
    boxes = _boxes(ax)
    assert any(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1:])
