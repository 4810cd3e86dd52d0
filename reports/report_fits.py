"""Stage ``report_fits``: ``reports/fits.html``, the data half of the paper, ours beside theirs.

One self-contained HTML file (inline SVG and base64 PNG, no network): the cleaning
funnel beside the paper's counts, the histogram of trip dates, the zone map, the
demand table beside the paper's, QQ plots for the paper's example zones and for
every selected zone, the goodness-of-fit table, the time bins (with several, the day's demand
profile and the per-bin fits as a heat map of zone x bin; with one, its constant-rate tests),
per-day means, and heatmaps of the demand model's matrices with our distances against the
paper's table. It names the service and the arrival clock of the trips (``model.json``,
:mod:`common.contracts.modelling_set`) where they are not the paper's yellow pickups, and on the request
clock shows the observed wait to pickup per network zone (``results/clean/waits.json``,
:mod:`common.contracts.waits`).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import polars as pl
from matplotlib.patches import Patch
from scipy import stats

from common import paths
from common.contracts import demand_model, modelling_set
from common.contracts import waits as waits_contract
from common.contracts import fits as contract
from common.contracts.fits import (
    CONSTANCY_FWER, NB_BETTER, NB_NO_BETTER, POISSON_HOLDS, POISSON_MISSES, TOO_FEW, TOO_FEW_DAYS, VERDICTS,
)
from common.errors import run_main
from common.io import atomic_outputs
from common.params import load
from reports.figures import OURS_COLOR, PAPER_COLOR, new_figure, png_data_uri, svg_text
from reports.html import inline_svg, render
from reports.schema import ReportView

PAPER = paths.PAPER_DIR
FLAG_COLORS = {"ok": "#3a9a5b", "overdispersed": "#e0a030", "trend": "#c8453a", "overdispersed+trend": "#8e5ea2",
               "too_few_arrivals": "#d9d9d9"}
PROFILE_ZONES = 5  # the busiest selected zones the day's profile draws one by one
PAPER_HOUR = (8.0, 9.0)  # the paper's one calibrated hour (Section 5.1), shaded in the profile
VERDICT_COLORS = {
    POISSON_HOLDS: "#3a9a5b", POISSON_MISSES: "#c8453a", NB_BETTER: "#e0a030", NB_NO_BETTER: "#8e5ea2",
    TOO_FEW: "#c9c9c9", TOO_FEW_DAYS: "#e4e4e4",
}
FUNNEL_LABELS = {
    "raw": "all trips of the month",
    "window": "pickup in the time window",
    "manhattan": "pickup and dropoff in the borough",
    "clean": "passes all cleaning filters",
    "before_holiday": "pickup before the holiday cut-off",
    "weekdays": "weekdays only (the modelling set)",
}


#: How the report names a service's trips (``model.json``'s ``service``, :mod:`common.contracts.modelling_set`).
SERVICE_TITLES = {"yellow": "yellow", "fhvhv": "High Volume FHV (Uber, Lyft, Via, Juno)"}
#: What a passenger's arrival is on each clock (``demand.arrival_time``), as the text names it.
ARRIVAL_WORDS = {"pickup": "pickup", "request": "request"}


def funnel_labels(arrival_time: str) -> dict[str, str]:
    """:data:`FUNNEL_LABELS` on the arrival clock: its steps read the request time on the request clock."""
    word = ARRIVAL_WORDS[arrival_time]
    return {k: v.replace("pickup ", f"{word} ", 1) if k in ("window", "before_holiday") else v
            for k, v in FUNNEL_LABELS.items()}


def paper_funnel() -> list[int]:
    return pl.read_csv(PAPER / "cleaning_funnel_dec2019.csv")["rows_remaining"].to_list()


def paper_demand() -> pl.DataFrame:
    return pl.read_csv(PAPER / "zone_demand_8to9am_weekdays_dec1to21_2019.csv").rename({"pickups": "paper_pickups"})


def paper_distances() -> tuple[list[int], np.ndarray]:
    df = pl.read_csv(PAPER / "distance_miles_20_zones.csv")
    return [int(c) for c in df.columns[1:]], df.drop("origin").to_numpy()


# ----------------------------------------------------------------------------- figures
def zone_map_figure(shapes_path: Path) -> str:
    """A map of the zones: network zones shaded, isolated ones hatched, IDs at centroids."""
    import geopandas as gpd

    zones = gpd.read_file(shapes_path, engine="pyogrio")
    net = zones["in_network"].astype(bool)
    fig, ax = new_figure(figsize=(5.5, 8))
    zones[net].plot(ax=ax, color="#cfe3f3", edgecolor="#3b6e98", linewidth=0.4)
    if (~net).any():
        zones[~net].plot(ax=ax, color="#f3d9cf", edgecolor="#a0522d", linewidth=0.4, hatch="///")
    c = zones.geometry.centroid
    for x, y, i in zip(c.x, c.y, zones["LocationID"]):
        ax.annotate(str(i), (x, y), ha="center", va="center", fontsize=4.5)
    ax.set_axis_off()
    ax.set_aspect("equal")
    ax.set_title("Taxi zones: connected network (blue), isolated (hatched)", fontsize=9)
    return svg_text(fig)


def funnel_figure(steps: list[dict], paper: list[int], by_month: list[dict] | None = None) -> str:
    """Rows after each step, ours and the paper's; with several months (``by_month``) one bar per month,
    the paper's (one month) beside them."""
    fig, ax = new_figure(figsize=(7, 2.8) if not by_month else (7, 2.2 + 0.35 * len(by_month)))
    names = [s["name"] for s in steps][::-1]
    y = np.arange(len(names))
    pap = (paper + [np.nan] * len(steps))[: len(steps)][::-1]
    if not by_month:
        ax.barh(y + 0.2, [s["rows"] for s in steps][::-1], height=0.38, color=OURS_COLOR, label="ours")
        ax.barh(y - 0.2, pap, height=0.38, color=PAPER_COLOR, label="paper")
    else:
        height = 0.8 / (len(by_month) + 1)
        for k, (m, color) in enumerate(zip(by_month, month_colors(len(by_month)))):
            ax.barh(y + 0.4 - height * (k + 0.5), [s["rows"] for s in m["steps"]][::-1], height=height * 0.95,
                    color=color, label=m["month"])
        ax.barh(y - 0.4 + height / 2, pap, height=height * 0.95, color=PAPER_COLOR, label="paper (2019-12)")
    ax.set_yticks(y, names)
    ax.set_xscale("log")
    ax.set_xlabel("rows remaining (log scale)")
    ax.legend(frameon=False, loc="lower right")
    return svg_text(fig)


def month_colors(n: int) -> list[str]:
    """``n`` shades of our colour, dark to light, for the months of a several-month run."""
    from matplotlib.colors import to_hex, to_rgb

    base = np.array(to_rgb(OURS_COLOR))
    return [to_hex(base + (1 - base) * (0.6 * k / max(n - 1, 1))) for k in range(n)]


def dates_figure(daily: pl.DataFrame, weekdays: list[int]) -> str:
    dates = daily["date"].to_list()
    months = len({(d.year, d.month) for d in dates})
    fig, ax = new_figure(figsize=(7 if months <= 1 else min(14, 3 + 4 * months), 2.6))
    colors = [
        "#c9c9c9" if not b else (OURS_COLOR if d.weekday() in weekdays else "#8fb3d3")
        for d, b in zip(dates, daily["before_holiday"].to_list())
    ]
    ax.bar(range(len(dates)), daily["rows"].to_list(), color=colors)
    if months <= 1:
        labels = [f"{d.day}\n{d.strftime('%a')[:2]}" for d in dates]
    else:  # several months: the day, and the month under each first day shown
        labels = [f"{d.day}" + (f"\n{d.strftime('%b %Y')}" if k == 0 or d.month != dates[k - 1].month else "")
                  for k, d in enumerate(dates)]
    ax.set_xticks(range(len(dates)), labels, fontsize=6 if months <= 1 else 4.5)
    ax.set_ylabel("clean trips in the window")
    ax.set_title("dark: modelling weekdays; light: weekend; grey: dropped (holiday season)", fontsize=7)
    return svg_text(fig)


def demand_figure(table: pl.DataFrame) -> str:
    both = table.filter(pl.col("paper_pickups").is_not_null() & (pl.col("pickups") > 0))
    fig, ax = new_figure(figsize=(4.2, 4))
    x, y = both["paper_pickups"].to_numpy(), both["pickups"].to_numpy()
    lim = [max(1, min(x.min(), y.min()) * 0.8), max(x.max(), y.max()) * 1.2]
    ax.plot(lim, lim, color=PAPER_COLOR, lw=0.8)
    ax.scatter(x, y, s=9, color=OURS_COLOR)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("paper: pickups 8-9 AM, weekdays 1-21 Dec")
    ax.set_ylabel("ours")
    return svg_text(fig)


def qq_figure(qq: pl.DataFrame, zone: int, title: str) -> str:
    z = qq.filter(pl.col("LocationID") == zone)
    fig, axes = new_figure(figsize=(7.5, 3.4), ncols=2)
    pooled = z.filter(pl.col("date") == "")
    ax = axes[0]
    top = float(max(pooled["exponential_s"].max(), pooled["empirical_s"].max()))
    ax.plot([0, top], [0, top], color=PAPER_COLOR, lw=0.8)
    ax.scatter(pooled["exponential_s"], pooled["empirical_s"], s=4, color=OURS_COLOR)
    ax.set_xlabel("exponential quantile (s)")
    ax.set_ylabel("observed interarrival quantile (s)")
    ax.set_title(f"{title}: all weekdays pooled", fontsize=8)
    ax = axes[1]
    days = sorted(d for d in z["date"].unique().to_list() if d)
    cmap = __import__("matplotlib").colormaps["viridis"]
    top = 0.0
    for k, d in enumerate(days):
        g = z.filter(pl.col("date") == d)
        ax.plot(g["exponential_s"], g["empirical_s"], lw=0.8, color=cmap(k / max(1, len(days) - 1)))
        top = max(top, float(g["exponential_s"].max()), float(g["empirical_s"].max()))
    ax.plot([0, top], [0, top], color=PAPER_COLOR, lw=0.8, ls="--")
    ax.set_xlabel("exponential quantile (s), each day's own mean")
    ax.set_title("each weekday separately (colour: date)", fontsize=8)
    if days:  # every date's colour: a colour bar with a tick per date, not a legend of two
        from matplotlib.cm import ScalarMappable
        from matplotlib.colors import Normalize

        bar = fig.colorbar(ScalarMappable(Normalize(0, max(1, len(days) - 1)), cmap=cmap), ax=ax, pad=0.02)
        bar.set_ticks(range(len(days)), labels=[d[5:] for d in days])
        bar.ax.tick_params(labelsize=5)
    return svg_text(fig)


def qq_grid(qq: pl.DataFrame, zones: list[int]) -> str:
    cols = 5
    rows = int(np.ceil(len(zones) / cols))
    fig, axes = new_figure(figsize=(10, 2.1 * rows), nrows=rows, ncols=cols, squeeze=False)
    for ax, zone in zip(axes.flat, zones):
        g = qq.filter((pl.col("LocationID") == zone) & (pl.col("date") == ""))
        if g.is_empty():
            ax.set_title(f"{zone}: too few", fontsize=7)
            continue
        top = float(max(g["exponential_s"].max(), g["empirical_s"].max()))
        ax.plot([0, top], [0, top], color=PAPER_COLOR, lw=0.7)
        ax.scatter(g["exponential_s"], g["empirical_s"], s=2, color=OURS_COLOR)
        ax.set_title(f"zone {zone}", fontsize=7)
        ax.tick_params(labelsize=5)
    for ax in list(axes.flat)[len(zones):]:
        ax.set_axis_off()
    fig.supxlabel("exponential quantile (s)", fontsize=7)
    fig.supylabel("observed quantile (s)", fontsize=7)
    fig.tight_layout()
    return png_data_uri(fig)


def daily_means_figure(daily: pl.DataFrame, zones: list[int]) -> str:
    fig, ax = new_figure(figsize=(7, 2.8))
    for zone, marker in zip(zones, "os^DvP"):
        g = daily.filter(pl.col("LocationID") == zone).sort("date")
        if g.is_empty():
            continue
        ax.plot(g["date"].to_list(), g["mean_interarrival_s"].to_list(), marker=marker, ms=3, lw=0.8, label=str(zone))
    ax.set_yscale("log")
    ax.set_ylabel("mean interarrival that day (s)")
    # beside the axes, not over them: inside, it covered a zone's line
    ax.legend(frameon=False, fontsize=7, title="zone", title_fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1))
    fig.autofmt_xdate()
    return svg_text(fig)


def holdout_figure(doc: dict, ranked: list[int]) -> str:
    """Held-out validation per zone (demand order): coverage of the 90% intervals, dispersion; colour: verdict."""
    zones = [doc["zones"][str(z)] for z in ranked if str(z) in doc["zones"]]
    ids = [z for z in ranked if str(z) in doc["zones"]]
    o = doc["overall"]
    x = np.arange(len(zones))
    colors = [VERDICT_COLORS[z["verdict"]] for z in zones]
    fig, (top, bottom) = new_figure(figsize=(10, 4.6), nrows=2, sharex=True, height_ratios=[1.25, 1])
    cov = [np.nan if z["coverage_90"] is None else z["coverage_90"] for z in zones]
    top.bar(x, cov, width=0.8, color=colors)
    nb = [(k, z["nb"]["coverage_90"]) for k, z in enumerate(zones) if z["nb"]]
    if nb:
        top.scatter([k for k, _ in nb], [c for _, c in nb], marker="D", s=10, facecolor="white", edgecolor="black",
                    linewidth=0.6, zorder=3, label="negative binomial's interval")
    top.axhline(0.9, color=PAPER_COLOR, lw=0.8, ls="--", label="nominal 90%")
    if o["coverage_90"] is not None:
        ci = o["coverage_90_ci"] if o["coverage_90_ci"]["low"] is not None else o["coverage_90_ci_zone_days"]
        top.axhspan(ci["low"], ci["high"], color=OURS_COLOR, alpha=0.15, lw=0)
        top.axhline(o["coverage_90"], color=OURS_COLOR, lw=1.0,
                    label=f"all assessed zones: {o['coverage_90']:.2f} [{ci['low']:.2f}, {ci['high']:.2f}]")
    top.set_ylim(0, 1.08)
    top.set_ylabel(f"held-out coverage\n({o['days_held_out']} days)")
    disp = [np.nan if z["dispersion"] is None else max(z["dispersion"], 1e-2) for z in zones]
    bottom.bar(x, disp, width=0.8, color=colors)
    bottom.set_yscale("log")
    low, high = np.nanmin(disp + [1.0]), np.nanmax(disp + [1.0])
    ticks = [t for t in (0.25, 0.5, 1, 2, 4, 8, 16, 32) if low / 2 <= t <= high * 2]
    bottom.set_yticks(ticks, [f"{t:g}" for t in ticks])
    bottom.minorticks_off()
    bottom.axhline(1.0, color=PAPER_COLOR, lw=0.8)
    k = o["days_fit"]
    if k >= 2:
        crit = float(stats.chi2.ppf(0.95, k - 1) / (k - 1))
        bottom.axhline(crit, color=PAPER_COLOR, lw=0.8, ls="--")
        bottom.annotate(f"5% critical\nvalue {crit:.2f}", (1.0, crit), xycoords=("axes fraction", "data"),
                        xytext=(3, 0), textcoords="offset points", fontsize=6, ha="left", va="center",
                        color="#555555")
    bottom.set_ylabel(f"dispersion index\n({k} fit days)")
    bottom.set_xticks(x, [str(i) for i in ids], rotation=90, fontsize=5)
    bottom.set_xlabel("zone, by weekday pickups (most on the left)")
    bottom.set_xlim(-0.7, len(zones) - 0.3)
    counts = o["verdicts"]
    handles = [Patch(color=VERDICT_COLORS[v], label=f"{v} ({counts[v]})") for v in VERDICTS if counts.get(v)]
    fig.legend(handles=handles + top.get_legend_handles_labels()[0], frameon=False, fontsize=6.5,
               loc="lower center", ncols=3, bbox_to_anchor=(0.5, 0.88))
    return svg_text(fig)


def _hours(clock_text: str) -> float:
    h, m, *sec = (int(x) for x in clock_text.split(":"))
    return h + m / 60 + (sec[0] if sec else 0) / 3600


def profile_figure(bins: pl.DataFrame, zones: list[int]) -> str:
    """The day's demand: pickups per hour of a weekday in each bin, all network zones (top) and the busiest."""
    per_bin = bins.group_by("bin", "start", "end", maintain_order=True).agg(pl.col("rate_per_hour").sum())
    edges = [_hours(x) for x in per_bin["start"].to_list()] + [_hours(per_bin["end"][-1])]
    fig, (top, bottom) = new_figure(figsize=(9, 4.6), nrows=2, sharex=True)
    top.stairs(per_bin["rate_per_hour"].to_numpy(), edges, fill=True, color=OURS_COLOR, alpha=0.85)
    top.set_ylabel("pickups per hour,\nall network zones")
    cmap = __import__("matplotlib").colormaps["tab10"]
    for k, zone in enumerate(zones):
        g = bins.filter(pl.col("LocationID") == zone).sort("bin")
        bottom.stairs(g["rate_per_hour"].to_numpy(), edges, color=cmap(k), lw=1.3, label=f"zone {zone}")
    bottom.set_ylabel("pickups per hour")
    bottom.set_xlabel("time of day (h)")
    bottom.legend(frameon=False, fontsize=6.5, ncols=len(zones))
    for ax in (top, bottom):
        if edges[0] < PAPER_HOUR[1] and PAPER_HOUR[0] < edges[-1]:
            ax.axvspan(*PAPER_HOUR, color=PAPER_COLOR, alpha=0.18, lw=0)
        ax.set_xlim(edges[0], edges[-1])
    top.set_title("weekday mean per bin; grey: the paper's 8-9 AM", fontsize=8)
    return svg_text(fig)


def flag_heatmap(bins: pl.DataFrame, zones: list[int]) -> str:
    """Zone (rows, by demand) x bin (columns), coloured by the bin's flag."""
    order = list(FLAG_COLORS)
    from matplotlib.colors import ListedColormap

    starts = bins.filter(pl.col("LocationID") == zones[0]).sort("bin")["start"].to_list()
    grid = np.array([[order.index(f) for f in bins.filter(pl.col("LocationID") == z).sort("bin")["flag"]]
                     for z in zones])
    fig, ax = new_figure(figsize=(min(10, 2.5 + 0.42 * len(starts)), 1.2 + 0.2 * len(zones)))
    ax.imshow(grid, cmap=ListedColormap([FLAG_COLORS[f] for f in order]), vmin=-0.5, vmax=len(order) - 0.5,
              aspect="auto", interpolation="nearest")
    ax.set_xticks(range(len(starts)), [s[:5] for s in starts], rotation=90, fontsize=6)
    ax.set_yticks(range(len(zones)), [str(z) for z in zones], fontsize=6)
    ax.set_xticks(np.arange(len(starts) + 1) - 0.5, minor=True)
    ax.set_yticks(np.arange(len(zones) + 1) - 0.5, minor=True)
    ax.grid(which="minor", color="white", lw=0.8)
    ax.tick_params(which="minor", length=0)
    ax.set_xlabel("bin (start)")
    ax.set_ylabel("zone, by demand")
    counts = {f: int((grid == k).sum()) for k, f in enumerate(order)}
    ax.legend(handles=[Patch(color=FLAG_COLORS[f], label=f"{f} ({counts[f]})") for f in order if counts[f]],
              frameon=False, fontsize=6.5, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return svg_text(fig)


def heatmap(matrix: np.ndarray, ids: list[int], title: str, unit: str, cmap: str = "viridis") -> str:
    fig, ax = new_figure(figsize=(4.6, 4))
    m = np.where(np.isfinite(matrix), matrix, np.nan)
    im = ax.imshow(m, cmap=cmap)
    ax.set_xticks(range(len(ids)), ids, rotation=90, fontsize=5)
    ax.set_yticks(range(len(ids)), ids, fontsize=5)
    ax.set_xlabel("destination j")
    ax.set_ylabel("origin i")
    ax.set_title(title, fontsize=8)
    fig.colorbar(im, ax=ax, shrink=0.8, label=unit)
    return png_data_uri(fig)


def distance_scatter(ours: np.ndarray, paper: np.ndarray) -> str:
    fig, ax = new_figure(figsize=(4.2, 4))
    iu = np.triu_indices_from(ours, 1)
    top = float(max(ours[iu].max(), paper[iu].max())) * 1.05
    ax.plot([0, top], [0, top], color=PAPER_COLOR, lw=0.8)
    ax.scatter(paper[iu], ours[iu], s=6, color=OURS_COLOR)
    ax.set_xlabel("paper's table (miles)")
    ax.set_ylabel("ours (miles)")
    return svg_text(fig)


# ------------------------------------------------------------------------------ context
def funnel_rows(steps: list[dict], paper: list[int], by_month: list[dict] | None = None,
                labels: dict[str, str] = FUNNEL_LABELS) -> list[dict]:
    """The funnel table's rows. With several months (the funnel's ``by_month``) ``rows`` is the total and
    ``months`` each month's rows (the table then shows no difference from the paper's one month)."""
    rows = []
    for k, s in enumerate(steps):
        p = paper[k] if k < len(paper) else None
        prev = steps[k - 1]["rows"] if k else None
        row = {
            "name": s["name"], "label": labels.get(s["name"], ""), "rows": s["rows"], "paper": p,
            "diff_pct": 100 * (s["rows"] - p) / p if p and not by_month else None,
            "kept_pct": 100 * s["rows"] / prev if prev else None,
        }
        if by_month:
            row["months"] = [m["steps"][k]["rows"] for m in by_month]
        rows.append(row)
    return rows


def months_text(funnel: dict, model: dict) -> str:
    """How the report names the data's months: ``month 2019-12``, or ``months 2019-10 to 2019-12 (3)``."""
    months = funnel.get("months")
    if not months:
        return f"month {model.get('month')}"
    return f"months {months[0]} to {months[-1]} ({len(months)})"


def demand_rows(fit_zones: pl.DataFrame) -> pl.DataFrame:
    pap = paper_demand().with_row_index("paper_rank", offset=1)
    return (
        fit_zones.select("LocationID", "zone", "pickups", "rank", "selected")
        .join(pap, on="LocationID", how="full", coalesce=True)
        .sort(["pickups", "paper_pickups"], descending=True, nulls_last=True)
    )


def distance_comparison(distances: pl.DataFrame, used: str) -> dict | None:
    """Distances between the paper's 20 zones from our centroids (the zones stage's two readings),
    against the paper's table."""
    p_ids, p_dist = paper_distances()
    d = distances.filter(pl.col("origin").is_in(p_ids) & pl.col("destination").is_in(p_ids))
    if d.height != len(p_ids) * (len(p_ids) - 1):
        return None
    pos = {z: k for k, z in enumerate(p_ids)}
    i = np.array([pos[z] for z in d["origin"].to_list()])
    j = np.array([pos[z] for z in d["destination"].to_list()])
    iu = np.triu_indices(len(p_ids), 1)
    out = {"used": used, "paper_heatmap": heatmap(p_dist, p_ids, "paper's distance table", "miles", "magma")}
    for kind in ("haversine", "paper"):
        m = np.zeros((len(p_ids), len(p_ids)))
        m[i, j] = d[f"{kind}_mi"].to_numpy()
        diff = m[iu] - p_dist[iu]
        out[kind] = {
            "figure": inline_svg(distance_scatter(m, p_dist)),
            "max_abs": float(np.abs(diff).max()), "mean_abs": float(np.abs(diff).mean()),
            "corr": float(np.corrcoef(m[iu], p_dist[iu])[0, 1]),
        }
    return out


def holdout_context(doc: dict, fit_zones: pl.DataFrame) -> dict:
    """The held-out validation (results/fit/holdout.json): figure, table rows, and the numbers the text quotes."""
    o = doc["overall"]
    ranked = fit_zones.sort("rank")
    names = dict(zip(ranked["LocationID"].to_list(), ranked["zone"].to_list()))
    rows = [{"LocationID": z, "zone": names.get(z, ""), **doc["zones"][str(z)]}
            for z in ranked["LocationID"].to_list() if str(z) in doc["zones"]]
    assessed = [r for r in rows if r["verdict"] not in (TOO_FEW, TOO_FEW_DAYS)]
    over = [r for r in assessed if r["nb"]]
    ci = o["coverage_90_ci"] or {}
    band = (ci.get("low"), ci.get("high")) if ci.get("low") is not None else (None, None)
    if o["coverage_90"] is None or band[0] is None:
        judged = None
    elif band[1] < o["interval_content"]:
        judged = "narrow"
    elif band[0] > o["interval_content"]:
        judged = "wide"
    else:
        judged = "consistent"
    n_days = o["days_fit"] + o["days_held_out"]
    per_zone_day = (o["pickups_fit"] + o["pickups_held_out"]) / max(1, o["zones"] * n_days)
    means = sorted(r["mean_per_day"] for r in rows)
    return {
        "doc": doc, "o": o, "rows": rows, "verdict_colors": VERDICT_COLORS, "judged": judged,
        "figure": inline_svg(holdout_figure(doc, ranked["LocationID"].to_list())),
        "n_overdispersed": len(over), "n_assessed": len(assessed),
        "median_dispersion": float(np.median([r["dispersion"] for r in assessed])) if assessed else None,
        "per_zone_day": per_zone_day, "median_mean": means[len(means) // 2] if means else 0.0,
        "median_interval": rows[len(rows) // 2]["interval_90"] if rows else [0, 0],
        "lowest_day": min(o["by_day"], key=lambda d: d["pickups"] / d["predicted"]) if o["by_day"] else None,
    }


def bin_rows(bins: pl.DataFrame, model: dict, n_days: int) -> list[dict]:
    """One row per bin: its pickups, the model's expected arrivals, the tests' rejections and the flags."""
    arrivals = model.get("expected_arrivals_per_bin")
    rows = []
    for k, g in bins.group_by("bin", maintain_order=True):
        tested = g.filter(pl.col("flag") != "too_few_arrivals")
        flags = dict(tested["flag"].value_counts().iter_rows())
        rows.append({
            "start": g["start"][0], "end": g["end"][0], "per_day": g["pickups"].sum() / max(n_days, 1),
            "expected": arrivals[k[0]] if arrivals else model.get("expected_arrivals_per_10h"),
            "tested": tested.height, "ks": tested.filter(pl.col("ks_pvalue") < 0.05).height,
            "ad": tested.filter(pl.col("ad_stat") > pl.col("ad_crit_5pct")).height,
            "overdispersed": flags.get("overdispersed", 0) + flags.get("overdispersed+trend", 0),
            "trend": flags.get("trend", 0) + flags.get("overdispersed+trend", 0),
            "flagged": tested.height - flags.get("ok", 0),
        })
    return rows


def bins_context(bins: pl.DataFrame, model: dict, selected: list[int]) -> dict:
    """The time bins (results/fit/bins.csv): the day's profile and the heat map with several, the tests' table."""
    n_bins = bins["bin"].n_unique()
    tested = bins.filter(pl.col("flag") != "too_few_arrivals")
    ctx = {
        "n": n_bins, "fwer": CONSTANCY_FWER, "family": 2 * tested.height, "tested": tested.height,
        "flagged": tested.filter(pl.col("flag") != "ok").height,
        "rows": bin_rows(bins, model, len(model["days"])), "flag_colors": FLAG_COLORS,
        "selected": bins.filter(pl.col("selected")).sort("rank", "bin").to_dicts(),
    }
    if n_bins > 1:
        ctx["profile"] = inline_svg(profile_figure(bins, selected[:PROFILE_ZONES]))
        ctx["profile_zones"] = len(selected[:PROFILE_ZONES])
        ctx["heatmap"] = inline_svg(flag_heatmap(bins, selected))
    return ctx


def waits_figure(rows: list[dict]) -> str:
    """Each network zone's wait to pickup (rows by median): 10th-90th percentile line, quartile box, median."""
    fig, ax = new_figure(figsize=(7, 1.2 + 0.12 * len(rows)))
    y = np.arange(len(rows))
    q = np.array([r["quantiles_min"] for r in rows]).reshape(len(rows), len(waits_contract.QUANTILES))
    ax.hlines(y, q[:, 0], q[:, 4], color=OURS_COLOR, lw=0.8)
    ax.barh(y, q[:, 3] - q[:, 1], left=q[:, 1], height=0.6, color=OURS_COLOR, alpha=0.35)
    ax.scatter(q[:, 2], y, s=8, color=OURS_COLOR, zorder=3)
    ax.set_yticks(y, [str(r["LocationID"]) for r in rows], fontsize=5)
    ax.set_xlim(left=0)
    ax.set_xlabel("wait to pickup, on_scene - request (min)")
    ax.set_ylabel("zone, by median wait")
    ax.set_title("line: 10th-90th percentile; box: quartiles; dot: median", fontsize=7)
    return svg_text(fig)


def waits_context(w: waits_contract.Waits | None, network: list[int], model_zones: list[int],
                  names: dict[int, str]) -> dict | None:
    """The wait-to-pickup section (results/clean/waits.json, on the request clock): the network zones' rows by
    median, the network's and the model's zones' means, the figure; None where the run has no waits."""
    if w is None:
        return None
    net = set(network)
    rows = sorted(({"LocationID": z.location_id, "zone": names.get(z.location_id, ""), "trips": z.trips,
                    "waits": z.waits, "mean_s": z.mean_s, "median_s": z.median_s, "p90_s": z.p90_s,
                    "quantiles_min": [x / 60 for x in z.quantiles_s]}
                   for z in w.zones if z.location_id in net and z.waits), key=lambda r: (r["median_s"], r["LocationID"]))
    return {"rows": rows, "network": w.of(network), "model": w.of(model_zones), "n_network": len(network),
            "figure": inline_svg(waits_figure(rows)) if rows else None}


def build_context(p) -> dict:
    f = contract.read()
    funnel, daily, zsum, fit_zones, fit_daily, qq, selection = (
        f.funnel, f.daily_counts, f.zones_summary, f.fit_zones, f.fit_daily, f.qq, f.selection)
    dm = demand_model.read(paths.MODEL_DIR)
    model = dm.info
    ids = list(dm.zone_ids)
    trips_are = modelling_set.of(model, paths.MODEL_DIR / demand_model.MODEL_FILE)

    with_qq = set(qq["LocationID"].unique().to_list())
    qq_zones = [z for z in p.qq_zones if z in with_qq]
    missing_qq = [z for z in p.qq_zones if z not in with_qq]
    paper_steps = paper_funnel()
    table = demand_rows(fit_zones)
    paper_top = paper_demand().head(len(selection["zones"]))["LocationID"].to_list()
    dist_cmp = distance_comparison(f.distances, model["distance"])
    rate_h = dm.rate * 3600
    tested = fit_zones.filter(pl.col("flag") == "ok")
    sel = fit_zones.filter(pl.col("selected")).sort("rank")
    network = f.zones.filter(pl.col("in_network").cast(pl.Boolean))["LocationID"].to_list()
    names = dict(zip(fit_zones["LocationID"].to_list(), fit_zones["zone"].to_list()))
    return {
        "title": f"Demand model fits: NYC TLC {SERVICE_TITLES[trips_are.service]} trips",
        "model": model,
        "trips_are": trips_are,
        "service_title": SERVICE_TITLES[trips_are.service],
        "service_named": trips_are != modelling_set.DEFAULT,  # the paper's yellow pickups name nothing new
        "arrival_word": ARRIVAL_WORDS[trips_are.arrival_time],
        "funnel": funnel_rows(funnel["steps"], paper_steps, funnel.get("by_month"),
                              funnel_labels(trips_are.arrival_time)),
        "funnel_fig": inline_svg(funnel_figure(funnel["steps"], paper_steps, funnel.get("by_month"))),
        "months": funnel.get("months"),
        "months_text": months_text(funnel, model),
        "rules": funnel["rules"],
        "funnel_meta": funnel,
        "dates_fig": inline_svg(dates_figure(daily, funnel["weekdays"])),
        "zones": zsum,
        "zone_map": inline_svg(zone_map_figure(paths.ZONES_SHAPES)),
        "demand_table": table.to_dicts(),
        "demand_fig": inline_svg(demand_figure(table)),
        "top_match": sorted(selection["zones"]) == sorted(paper_top),
        "selection": selection,
        "paper_top": paper_top,
        "qq_zones": [{"zone": z, "figure": inline_svg(qq_figure(qq, z, f"zone {z}")),
                      "row": fit_zones.filter(pl.col("LocationID") == z).to_dicts()[0]} for z in qq_zones],
        "missing_qq": missing_qq,
        "qq_grid": qq_grid(qq, sel["LocationID"].to_list()),
        "tests": fit_zones.sort("rank").to_dicts(),
        "n_tested": tested.height,
        "ks_reject": tested.filter(pl.col("ks_pvalue") < 0.05).height,
        "ad_reject": tested.filter(pl.col("ad_stat") > pl.col("ad_crit_5pct")).height,
        "daily_fig": inline_svg(daily_means_figure(fit_daily, qq_zones or sel["LocationID"].head(3).to_list())),
        "selected": sel.to_dicts(),
        "heatmaps": [
            heatmap(rate_h, ids, "arrival rate λ_ij", "passengers per hour"),
            heatmap(dm.mean_trip_time / 60, ids, "mean observed trip time", "minutes", "cividis"),
            heatmap(dm.distance, ids, f"distance d_ij ({model['distance']})", "miles", "magma"),
            heatmap(dm.travel_time / 60, ids, f"travel time t_ij ({model['travel_time']})", "minutes", "cividis"),
        ],
        "dist_cmp": dist_cmp,
        "holdout": holdout_context(f.holdout, fit_zones),  # a new figure, after every figure made before it
        "bins": bins_context(f.bins, model, sel["LocationID"].to_list()),  # and these after it
        # and the waits' last: the other figures are those of a run without them
        "waits": waits_context(waits_contract.read(waits_contract.PATH), network, ids, names),
        "min_arrivals": selection.get("min_arrivals"),
        "footer": f"Generated by reports.report_fits from {model.get('source')} data, {months_text(funnel, model)}.",
    }


def main() -> None:
    params = load(ReportView)
    ctx = build_context(params.report)
    html = render("fits.html.j2", **ctx)
    with atomic_outputs(paths.FITS_REPORT) as (tmp,):
        tmp.write_text(html)
    print(f"wrote {paths.FITS_REPORT} ({len(html) / 1e6:.1f} MB)", file=sys.stderr)


if __name__ == "__main__":
    run_main(main)
