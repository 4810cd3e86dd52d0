"""Stage ``report_results``: ``reports/results.html``, the paper's results beside ours.

One self-contained HTML file (inline SVG and base64 PNG, no network): for each
fleet the paper's Tables 1 and 2 beside our evaluation (95% intervals across test
episodes), the alpha trade-off, training curves (the paper's loss and reward
figure), the sample path of the imbalance p_i - v_i under PPO (the paper's
sample-path figure), a wait-versus-EVMT scatter of every policy, and the fluid
bound on the fleet the demand needs. With a demand model of several time bins it
also says the episode's horizon and the bins, and gives each bin's fluid bound
(the peak bin's is the one a fleet must cover, :mod:`sim.fluid`). On the High Volume FHV
requests (``demand.arrival_time: request``) it sets the ridehailing companies' own wait to
pickup (``results/clean/waits.json``, :mod:`common.contracts.waits`) beside each policy's
simulated wait per passenger; any other run has no such section.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from common import paper
from common.contracts import curves, evaluation, readings, sweep as sweep_contract, training
from common.contracts import waits as waits_contract
from common.contracts.evaluation import TABLE
from common.errors import UserError, run_main
from common.io import atomic_outputs
from common.params import load
from reports.figures import OURS_COLOR, PAPER_COLOR, new_figure, png_data_uri, svg_text
from reports.html import inline_svg, render
from reports.schema import ReportView

REPORT = Path("reports/results.html")
# Colours for policies that name none, in the evaluation's order (matplotlib's tab10, without the ones taken).
SPARE_COLORS = ("#ff7f0e", "#17becf", "#e377c2", "#8c564b", "#bcbd22", "#9467bd", "#d62728", "#2ca02c")
# The policies of the paper, in its tables' order (PPO first, None last), and the colours they are drawn in.
COLORS: dict[str, str] = {}
ORDER: list[str] = []


def set_policies(policies: dict[str, dict]) -> None:
    """The evaluation's policies (``metrics.json``'s ``policies``: name -> color, learned), in its order:
    their colours (a policy without one gets the next spare one) and their order in the tables."""
    spare = iter(SPARE_COLORS * (1 + len(policies) // len(SPARE_COLORS)))
    COLORS.clear()
    COLORS.update({name: p.get("color") or next(spare) for name, p in policies.items()})
    ORDER[:] = list(policies)


# ------------------------------------------------------------------------ inputs
def paper_rows(fleet: int) -> list[dict]:
    return paper.rows(fleet)


def read_live(run_dir: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """DVCLive's curves (step, value) of one training run."""
    return {k: (np.array(s), np.array(v)) for k, (s, v) in training.read_curves(run_dir).items()}


# ----------------------------------------------------------------------- figures
SEED_STYLES = ("-", "--", ":", "-.")


def training_figure(runs: dict[int, dict], fleet: int) -> str:
    """The paper's Figure 3 panels, one line per training seed (``runs``: seed -> curves)."""
    panels = [("policy_loss", "policy loss"), ("value_loss", "value loss"), ("episode_reward", "reward per episode")]
    fig, axes = new_figure(figsize=(10, 2.8), ncols=3)
    for ax, (key, label) in zip(axes, panels):
        for k, (seed, curves) in enumerate(runs.items()):
            if key in curves:
                x, y = curves[key]
                ax.plot(x + 1, y, color=OURS_COLOR, lw=1, ls=SEED_STYLES[k % len(SEED_STYLES)], label=f"seed {seed}")
        ax.set_title(label, fontsize=8)
        ax.set_xlabel("iteration")
    if len(runs) > 1:
        axes[2].legend(frameon=False, fontsize=7)
    fig.suptitle(f"fleet {fleet}", fontsize=9)
    fig.tight_layout()
    return svg_text(fig)


def validation_figure(runs: dict[int, dict], baseline: dict | None, fleet: int) -> str | None:
    """Each seed's greedy policy on the validation episodes at every checkpoint, against the iterations,
    beside MaxWeight's level on the same episodes (against wall time: ``dvc plots``,
    :data:`common.contracts.curves.CLOCK_TABLE`)."""
    if not any("val_avg_wait_min" in c for c in runs.values()):
        return None
    fig, axes = new_figure(figsize=(8, 2.6), ncols=2)
    for ax, key, base_key, label in ((axes[0], "val_avg_wait_min", "avg_wait_min", "average wait (min)"),
                                     (axes[1], "val_evmt_miles", "evmt_miles", "EVMT per episode (mi)")):
        for k, (seed, curves) in enumerate(runs.items()):
            if key in curves:
                steps, y = curves[key]
                ax.plot(steps + 1, y, marker="o", ms=2.0, lw=1, color=COLORS["PPO"],
                        ls=SEED_STYLES[k % len(SEED_STYLES)], label=f"PPO seed {seed} (greedy)")
        if baseline and base_key in baseline:
            ax.axhline(baseline[base_key], color=COLORS["MaxWeight"], lw=1, ls="--", label="MaxWeight")
        ax.set_xlabel("iteration")
        ax.set_title(f"validation: {label}", fontsize=8)
    axes[0].set_yscale("log")
    axes[0].legend(frameon=False, fontsize=7)
    fig.suptitle(f"fleet {fleet}: validation episodes (seeds apart from the test seeds)", fontsize=8)
    fig.tight_layout()
    return svg_text(fig)


def sample_path_figure(paths: dict, fleet: int, policy: str, day_start_s: int | None = None) -> str | None:
    """p_i - v_i at every decision of test episode 0; against the time of day when the model has time
    bins (``day_start_s``: episode step 0 in seconds after midnight)."""
    key_p, key_v = f"p/{fleet}/{policy}", f"v/{fleet}/{policy}"
    if key_p not in paths:
        return None
    imbalance = paths[key_p].astype(float) - paths[key_v].astype(float)
    t_h = (paths["decision_t"][: imbalance.shape[0]] + (day_start_s or 0)) / 3600
    fig, ax = new_figure(figsize=(10, 3.2))
    cmap = __import__("matplotlib").colormaps["tab20"]
    for i, zone in enumerate(paths["zone_ids"]):
        ax.plot(t_h, imbalance[:, i], lw=0.7, color=cmap(i % 20), label=str(zone))
    ax.axhline(0, color="black", lw=0.5)
    ax.set_xlabel("time (hours)" if day_start_s is None else "time of day (hours)")
    ax.set_ylabel("p_i − v_i at decisions")
    ax.set_title(f"{policy}, fleet {fleet}, test episode 0", fontsize=8)
    ax.legend(ncol=10, fontsize=5.5, frameon=False, loc="upper center", bbox_to_anchor=(0.5, -0.22))
    return png_data_uri(fig)


def tradeoff_figure(sweep: dict | None, paper: list[dict]) -> str | None:
    pap = [r for r in paper if r["algorithm"] == "PPO" and r["alpha"] is not None]
    ours = []
    if sweep:
        for a, m in sorted(sweep["alphas"].items(), key=lambda kv: float(kv[0])):
            if m.get("rel_cost_wait") is not None:
                ours.append((float(a), m["rel_cost_wait"], m["rel_evmt"], m.get("ci95", {})))
    if not pap and not ours:
        return None
    fig, axes = new_figure(figsize=(9, 3.2), ncols=2)
    for ax, idx, label, log in ((axes[0], 1, "relative cost of waiting", True), (axes[1], 2, "relative EVMT", False)):
        if pap:
            ax.plot([r["alpha"] for r in pap], [r["rel_cost_wait" if idx == 1 else "rel_evmt"] for r in pap],
                    marker="s", color=PAPER_COLOR, label="paper")
        if ours:
            key = "rel_cost_wait" if idx == 1 else "rel_evmt"
            x = [o[0] for o in ours]
            y = [o[idx] for o in ours]
            lo = [y_ - (o[3].get(key) or [y_, y_])[0] for o, y_ in zip(ours, y)]
            hi = [(o[3].get(key) or [y_, y_])[1] - y_ for o, y_ in zip(ours, y)]
            ax.errorbar(x, y, yerr=[lo, hi], marker="o", color=COLORS["PPO"], capsize=2, label="ours (95% CI)")
        ax.axhline(1.0, color=COLORS["MaxWeight"], lw=0.8, ls="--", label="MaxWeight = 1")
        ax.set_xscale("log")
        if log:
            ax.set_yscale("log")
        ax.set_xlabel("α")
        ax.set_title(label, fontsize=8)
    axes[0].legend(frameon=False, fontsize=7)
    fig.tight_layout()
    return svg_text(fig)


#: Where a point's label may go, in points from the point (dx, dy, horizontal alignment), in the order tried.
LABEL_SPOTS = ((4, 3, "left"), (4, -9, "left"), (-4, 3, "right"), (-4, -9, "right"), (4, 10, "left"),
               (-4, 10, "right"), (4, -16, "left"), (-4, -16, "right"), (0, 17, "center"), (0, -23, "center"))


def place_labels(ax, labels: list[tuple[str, float, float]], fontsize: float) -> None:
    """Annotate each (text, x, y) at the first of :data:`LABEL_SPOTS` whose box overlaps no label placed
    before (boxes estimated from the text's length; in display points), else at the first spot."""
    ax.autoscale_view()
    to_pt = ax.figure.dpi_scale_trans.inverted() + __import__("matplotlib").transforms.Affine2D().scale(72)
    placed: list[tuple[float, float, float, float]] = []
    for text, x, y in labels:
        px, py = to_pt.transform(ax.transData.transform((x, y)))
        w, h = 0.6 * fontsize * len(text), fontsize
        for dx, dy, ha in LABEL_SPOTS:
            left = px + dx - {"left": 0, "right": w, "center": w / 2}[ha]
            box = (left, py + dy, left + w, py + dy + h)
            if not any(box[0] < b[2] and b[0] < box[2] and box[1] < b[3] and b[1] < box[3] for b in placed):
                break
        else:
            dx, dy, ha = LABEL_SPOTS[0]
            left = px + dx
            box = (left, py + dy, left + w, py + dy + h)
        placed.append(box)
        ax.annotate(text, (x, y), textcoords="offset points", xytext=(dx, dy), fontsize=fontsize, ha=ha)


def scatter_figure(fleet_metrics: dict, fleet: int, extra: dict | None = None, episode_h: float = 10) -> str:
    fig, ax = new_figure(figsize=(5.5, 4))
    labels: list[tuple[str, float, float]] = []
    points = dict(fleet_metrics)
    for name, m in (extra or {}).items():
        points.setdefault(name, m)
    for name, m in points.items():
        w, e = m.get("avg_wait_min"), m.get("evmt_miles")
        if w is None or e is None:
            continue
        ci = m.get("ci95") or {}
        cw, ce = ci.get("avg_wait_min") or [w, w], ci.get("evmt_miles") or [e, e]
        base = name.split("(")[0]
        ax.errorbar(e, max(w, 1e-3), xerr=[[e - ce[0]], [ce[1] - e]], yerr=[[w - cw[0]], [cw[1] - w]],
                    fmt="o", ms=4, capsize=2, color=COLORS[base],
                    alpha=1.0 if "(" not in name else 0.55)
        labels.append((name, e, max(w, 1e-3)))
    ax.set_yscale("log")
    place_labels(ax, labels, fontsize=6)
    ax.set_xlabel(f"EVMT per {episode_h:g}-hour episode (miles)")
    ax.set_ylabel("average wait (minutes, log scale)")
    ax.set_title(f"fleet {fleet}: lower left is better (bars: 95% CI across test episodes)", fontsize=7)
    return svg_text(fig)


# ------------------------------------------------------------------------ tables
def ci_half(m: dict, key: str) -> float | None:
    ci = (m.get("ci95") or {}).get(key)
    return None if not ci else (ci[1] - ci[0]) / 2


def table(fleet_metrics: dict, paper_rows_: list[dict], alpha: float, sweep: dict | None) -> list[dict]:
    """The rows of the table beside the paper's Table 1/2: every PPO alpha, then the benchmarks in the
    evaluation's order, then what only the paper has. Cells: ``ours``, ``pe`` (the paper's episode),
    ``paper``, ``ci`` (half-widths), for every metric of :data:`common.contracts.evaluation.TABLE`."""
    pap = {r["algorithm"] if r["algorithm"] != "PPO" else f"PPO({r['alpha']:g})": r for r in paper_rows_}
    ours = {f"PPO({alpha:g})" if name == "PPO" else name: m for name, m in fleet_metrics.items()}
    if sweep:
        for a, m in sweep["alphas"].items():
            ours.setdefault(f"PPO({float(a):g})", m)
    unknown = [n for n in fleet_metrics if n not in ORDER]
    if unknown:
        raise UserError(f"{evaluation.OUT_DIR / 'metrics.json'}: policy {unknown[0]!r} is not among its "
                        f"'policies' ({', '.join(ORDER)})")
    names = sorted((n for n in ours if n.startswith("PPO(")), key=lambda n: float(n[4:-1]))
    names += [n for n in ORDER if n != "PPO" and (n in ours or n in pap)]
    names += [n for n in pap if n not in names]
    extra = ("total_wait_min", "evmt_miles", "served", "waiting_at_end")
    rows = []
    for name in names:
        m = {**dict.fromkeys([c.name for c in TABLE] + list(extra)), **ours.get(name, {})}
        p = {**dict.fromkeys(c.paper for c in TABLE), **pap.get(name, {})}
        pe = {**dict.fromkeys(c.name for c in TABLE), **(m.get("paper_episode") or {})}
        rows.append({"name": name, "main": name == f"PPO({alpha:g})" and "PPO" in fleet_metrics, "ours": m,
                     "paper": p, "pe": pe, "ci": {c.name: ci_half(m, c.name) for c in TABLE}})
    return rows


def paired_difference(episodes: list[dict], fleet: int, key: str, a: str = "PPO", b: str = "MaxWeight"):
    """Mean and 95% t-interval of a - b over the same test episodes (common random numbers), for a
    policy evaluated once (no training seeds)."""
    from scipy.stats import t as student_t

    x = {r["episode"]: float(r[key]) for r in episodes if int(r["fleet"]) == fleet and r["policy"] == a}
    y = {r["episode"]: float(r[key]) for r in episodes if int(r["fleet"]) == fleet and r["policy"] == b}
    d = np.array([x[e] - y[e] for e in x if e in y])
    if len(d) < 2:
        return None
    half = float(student_t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / np.sqrt(len(d)))
    return {"mean": float(d.mean()), "ci95": [float(d.mean()) - half, float(d.mean()) + half]}


def verdict(fleet_metrics: dict, episodes: list[dict], fleet: int) -> dict | None:
    """Does PPO beat MaxWeight on total wait and on EVMT by more than the 95% intervals?

    ``separate``: the two policies' intervals do not overlap; ``paired``: the interval
    of the difference PPO - MaxWeight on the same passengers lies below zero (the sharper
    test). With several training seeds both use the across-seed figures of ``across_seeds``
    (:mod:`sim.evaluation.across_seeds`): PPO's interval is the two-way bootstrap over seeds and episodes, and the
    difference's interval resamples seeds and episodes, so the claim is about the method, not
    about one trained policy.
    """
    ppo, mw = fleet_metrics.get("PPO"), fleet_metrics.get("MaxWeight")
    if not ppo or not mw:
        return None
    across = ppo.get("across_seeds")
    out = {"separate": {}, "paired": {}, "difference": {}, "seeds": len(across["seeds"]) if across else 1}
    for key in ("total_wait_min", "evmt_miles"):
        a, b = (ppo.get("ci95") or {}).get(key), (mw.get("ci95") or {}).get(key)
        out["separate"][key] = bool(a and b and a[1] < b[0])
        if across and "vs_baseline" in across:
            diff = across["vs_baseline"][key] if across["vs_baseline"][key]["ci95"] else None
        else:
            diff = paired_difference(episodes, fleet, key)
        out["difference"][key] = diff
        out["paired"][key] = bool(diff and diff["ci95"][1] < 0)
    out["separate"]["both"] = out["separate"]["total_wait_min"] and out["separate"]["evmt_miles"]
    out["paired"]["both"] = out["paired"]["total_wait_min"] and out["paired"]["evmt_miles"]
    return out


def seed_rows(ppo: dict | None, trainings: dict[int, dict]) -> list[dict]:
    """One row per training seed: its test figures and how its training went."""
    if not ppo or "seeds" not in ppo:
        return []
    rows = []
    for m in ppo["seeds"]:
        t = trainings.get(m["seed"]) or {}
        rows.append({"seed": m["seed"], "m": m, "pe": m.get("paper_episode") or {},
                     "wait_ci": ci_half(m, "avg_wait_min"), "state": t.get("state") or {}})
    return rows


OTHER_KEYS = ("avg_wait_min", "rebalance_trips", "avg_evmt_per_trip", "evmt_miles")
BP_KEYS = (("avg_wait_min", "avg_wait_min"), ("rebalance_trips", "rebalance_trips"), ("avg_evmt_per_trip", "avg_evmt"))
BP_SHOWN = 12  # readings listed, closest first


def backpressure_table(study: dict | None) -> dict | None:
    """Each BackPressure reading on the paper's episode beside the paper's BackPressure, closest first.

    Closeness: the mean absolute log-ratio of wait, trips and EVMT per trip at every fleet the
    paper reports (values below 0.001 count as 0.001).
    """
    if not study or not study["readings"]:
        return None
    rows_in = study["readings"]
    paper_bp = {}
    for fleet in rows_in[0]["fleets"]:
        row = next((r for r in paper_rows(int(fleet)) if r["algorithm"] == "BackPressure"), None)
        if row:
            paper_bp[fleet] = row
    chosen = tuple(study["chosen"][k] for k in readings.KEYS)
    rows = []
    for r in rows_in:
        logs = [abs(np.log(max(r["fleets"][f][ours], 1e-3) / max(p[theirs], 1e-3)))
                for f, p in paper_bp.items() for ours, theirs in BP_KEYS]
        key = tuple(r[k] for k in readings.KEYS)
        rows.append({**r, "score": float(np.mean(logs)) if logs else None, "default": key == chosen})
    rows.sort(key=lambda r: (r["score"] is None, r["score"] or 0.0))
    shown = rows[:BP_SHOWN] + [r for r in rows[BP_SHOWN:] if r["default"]]
    return {"rows": shown, "paper": paper_bp, "fleets": list(rows_in[0]["fleets"]), "total": len(rows)}


def other_network(met: dict) -> dict | None:
    """The benchmarks and the fluid bound on the same demand with the other distance reading."""
    other = met.get("other_network")
    if not other:
        return None
    rows = []
    for fleet, fm in other["fleets"].items():
        ours = met["fleets"].get(fleet, {})
        for name, m in fm.items():
            rows.append({"fleet": int(fleet), "name": name, "alt": m, "alt_pe": m.get("paper_episode") or {},
                         "main": ours.get(name, {}), "main_pe": (ours.get(name) or {}).get("paper_episode") or {}})
    return {"distance": other["distance"], "bounds": other["fluid_bound"], "rows": rows}


# ------------------------------------------------------------------- time bins
def bins_section(settings: dict) -> dict | None:
    """The bins, the horizon and the fluid bound of each bin, from ``metrics.json``'s settings (None with one bin).

    The bound a fleet must cover is the peak bin's; the mean rate's is shown beside it.
    """
    model = settings["model"]
    bound = model.get("bins_fluid_bound")
    if not model.get("bins") or not bound:
        return None
    bins = model["bins"]
    horizon = settings["horizon_s"]
    return {"bins": bins, "first": bins[0]["start"], "last": bins[-1]["end"], "horizon_s": horizon,
            "horizon_h": horizon / 3600, "decisions": horizon // settings["rebalance_interval"],
            "peak": bound["bins"][bound["peak_bin"]], "min_fleet": bound["min_fleet"], "mean": bound["mean_rate"],
            "rows": bound["bins"], "peak_index": bound["peak_bin"]}


def bin_wait_figure(fleet_metrics: dict, binned: dict, fleet: int) -> str | None:
    """Each policy's average wait per bin of arrival (``by_bin`` of metrics.json), against the time of day."""
    lines = {name: m["by_bin"]["avg_wait_min"] for name, m in fleet_metrics.items() if m.get("by_bin")}
    if not lines:
        return None
    edges = [_seconds(b["start"]) / 3600 for b in binned["rows"]] + [_seconds(binned["rows"][-1]["end"]) / 3600]
    fig, ax = new_figure(figsize=(8, 3.0))
    for name, wait in lines.items():  # a step per bin, drawn to the bin's end
        y = np.maximum(list(wait) + [wait[-1]], 1e-3)  # log scale: waits span minutes to hours
        ax.step(edges, y, where="post", lw=1.2, color=COLORS.get(name.split("(")[0], OURS_COLOR), label=name)
    ax.set_yscale("log")
    ax.set_xlabel("time of day of arrival (hours)")
    ax.set_ylabel("average wait (minutes, log scale)")
    ax.set_title(f"fleet {fleet}: average wait per time bin of arrival (mean over test episodes)", fontsize=8)
    ax.legend(frameon=False, fontsize=7)
    fig.tight_layout()
    return svg_text(fig)


def _seconds(clock_text: str) -> int:
    h, m, s = (int(x) for x in clock_text.split(":"))
    return 3600 * h + 60 * m + s


# ------------------------------------------------------------ impatient passengers
def replay_section(met: dict) -> dict | None:
    """Every policy on the recorded trips beside the Poisson test episodes, and the two rankings."""
    rep = met.get("replay")
    if not rep:
        return None
    fleets = []
    for fleet, by_policy in rep["fleets"].items():
        ranks = rep["rankings"][fleet]
        poisson = met["fleets"].get(fleet, {})
        rows = []
        for name, m in by_policy.items():
            p = poisson.get(name, {})
            rows.append({
                "name": name, "replay": m, "poisson": p,
                "rank": {key: (ranks[key]["poisson"].index(name) + 1 if name in ranks[key]["poisson"] else None,
                               ranks[key]["replay"].index(name) + 1 if name in ranks[key]["replay"] else None)
                         for key in ranks},
            })
        rows.sort(key=lambda r: r["rank"]["avg_wait_min"][1] or 0)
        fleets.append({"fleet": int(fleet), "rows": rows, "ranks": ranks})
    return {**{k: rep[k] for k in ("synthetic", "data_source", "days", "trips_per_day", "episodes", "days_repeat",
                                   "windows_per_episode")}, "fleets": fleets,
            "trip_time": rep.get("trip_time", "model"), "trip_time_s": rep.get("trip_time_s")}


def abandonment_figure(rows: list[dict], patience_s: float) -> str:
    """Per fleet, each policy's average wait against its abandon rate (bars: 95% across test episodes).

    With impatient passengers a policy can look quick by losing riders: the waits of those who left
    count only up to their leaving, so lower left is better only on both axes at once.
    """
    fleets = list(dict.fromkeys(r["fleet"] for r in rows))
    fig, axes = new_figure(figsize=(4.6 * len(fleets), 3.6), ncols=len(fleets), squeeze=False)
    for ax, fleet in zip(axes[0], fleets):
        for r in (r for r in rows if r["fleet"] == fleet):
            x, y = 100 * r["rate"], r["wait"]
            if y is None:
                continue
            xe, ye = 100 * (r["rate_ci"] or 0.0), r["wait_ci"] or 0.0
            ax.errorbar(x, y, xerr=xe, yerr=ye, fmt="o", ms=4, capsize=2,
                        color=COLORS.get(r["name"].split("(")[0], OURS_COLOR))
            ax.annotate(r["name"], (x, y), textcoords="offset points", xytext=(4, 3), fontsize=6)
        ax.set_xlabel("riders who left unserved (% of arrivals)")
        ax.set_ylabel("average wait (minutes)")
        ax.set_title(f"fleet {fleet}, mean patience {patience_s:g} s", fontsize=8)
    fig.tight_layout()
    return svg_text(fig)


def abandonment_section(met: dict) -> dict | None:
    """The abandonment rates per fleet and policy (metrics with ``abandon_rate`` only), and the figure."""
    rows = []
    for fleet, fm in met["fleets"].items():
        for name, m in fm.items():
            if m.get("abandon_rate") is None:
                continue
            rows.append({"fleet": int(fleet), "name": name, "rate": m["abandon_rate"],
                         "rate_ci": ci_half(m, "abandon_rate"), "abandoned": m.get("abandoned"),
                         "abandoned_ci": ci_half(m, "abandoned"), "wait": m.get("avg_wait_min"),
                         "wait_ci": ci_half(m, "avg_wait_min"), "served": m.get("served"),
                         "pe_rate": (m.get("paper_episode") or {}).get("abandon_rate")})
    if not rows:
        return None
    patience = met.get("settings", {}).get("patience_s")
    finite = patience is not None and np.isfinite(patience)
    return {"rows": rows, "patience_s": patience,
            "figure": inline_svg(abandonment_figure(rows, patience)) if finite else None}


#: The observed waits' shares below these (seconds): multiples of the histogram's bins, so exact.
OBSERVED_BELOW_S = (60, 300)


def observed_waits(w: waits_contract.Waits | None, met: dict, alpha: float) -> dict | None:
    """The companies' observed wait to pickup over the model's zones beside each policy's simulated wait per
    passenger, per fleet; None where the run has no observed waits (every run but the HVFHV request clock's)."""
    if w is None:
        return None
    zones = [int(z) for z in met["settings"]["zones"]]
    model = w.of(zones)
    by_zone = {z.location_id: z for z in w.zones}
    medians = [by_zone[z].median_s for z in zones if z in by_zone and by_zone[z].waits]
    hist = np.array(model.histogram)
    below = [{"s": s, "share": float(hist[:s // waits_contract.BIN_S].sum() / model.waits) if model.waits else None}
             for s in OBSERVED_BELOW_S]
    observed_min = model.mean_s / 60 if model.mean_s is not None else None
    fleets = []
    for key, fm in met["fleets"].items():
        rows = []
        for name, m in fm.items():
            wait = m.get("avg_wait_min")
            rows.append({"name": f"PPO({alpha:g})" if name == "PPO" else name, "wait": wait,
                         "wait_ci": ci_half(m, "avg_wait_min"),
                         "ratio": wait / observed_min if wait is not None and observed_min else None})
        fleets.append({"fleet": int(key), "rows": rows})
    return {"model": model, "observed_min": observed_min, "n_zones": len(zones),
            "without": [z for z in zones if z not in by_zone or not by_zone[z].waits],
            "median_range_min": (min(medians) / 60, max(medians) / 60) if medians else None,
            "below": below, "network": w.of(list(by_zone)), "fleets": fleets,
            "synthetic": met["settings"]["model"].get("source") == "sample"}


def build_context() -> dict:
    ev = evaluation.read()
    met, episodes, paths = ev.metrics, ev.episodes, ev.paths
    set_policies(met.get("policies") or {})
    settings = met["settings"]
    alpha = settings["alpha"]
    sweep = sweep_contract.read()
    model = {**settings["model"], "zones": settings["zones"]}
    bounds = model["fluid_bound"]
    other = other_network(met)
    binned = bins_section(settings)
    # The fleet a demand needs: the one bound, or with time bins the peak bin's.
    fleet_bound = binned["min_fleet"] if binned else bounds["min_fleet"]
    day_start = _seconds(binned["first"]) if binned else None
    episode_h = settings["horizon_s"] / 3600
    sweep_fleet = int(sweep["fleet"]) if sweep else None
    sweep_for_fleet = {f"PPO({float(a):g})": m for a, m in sweep["alphas"].items()} if sweep else {}
    size_of = {m: spec for spec, m in settings.get("fleet_sizes", {}).items() if spec != str(m)}
    seeds = settings.get("training_seeds") or []
    fleets, all_runs, baselines = [], {}, {}
    for key, fm in met["fleets"].items():
        fleet = int(key)
        runs = {s: c for s in seeds if (c := read_live(training.run_dir(training.LIVE, fleet, s)))}
        trainings = {s: t for s in seeds if (t := training.read_summary(training.run_files(training.MODELS, fleet,
                                                                                           s).summary))}
        summary = trainings.get(seeds[0]) if seeds else None
        all_runs[fleet], baselines[fleet] = runs, summary and summary.get("baseline")
        fleets.append({
            "fleet": fleet,
            "size": size_of.get(fleet),  # "1.25x" when eval.fleets gave it relative to the fluid bound
            "rows": table(fm, paper_rows(fleet), alpha, sweep if sweep_fleet == fleet else None),
            "verdict": verdict(fm, episodes, fleet),
            "ppo": fm.get("PPO"), "mw": fm.get("MaxWeight"),
            "paper_mw": paper.MAXWEIGHT_TOTALS.get(fleet),
            "scatter": inline_svg(scatter_figure(fm, fleet, sweep_for_fleet if sweep_fleet == fleet else None,
                                                 episode_h)),
            "training": inline_svg(training_figure(runs, fleet)) if runs else None,
            "validation": (inline_svg(v) if (v := validation_figure(runs, summary and summary.get("baseline"), fleet))
                           else None),
            "summary": summary,
            "seed_rows": seed_rows(fm.get("PPO"), trainings),
            "across": (fm.get("PPO") or {}).get("across_seeds"),
            "bin_waits": (inline_svg(fig) if binned and (fig := bin_wait_figure(fm, binned, fleet)) else None),
            "path_ppo": sample_path_figure(paths, fleet, "PPO", day_start),
            "path_mw": sample_path_figure(paths, fleet, "MaxWeight", day_start),
            "saturated": fleet < fleet_bound,
            "paper_arrivals": next((m["paper_episode"]["arrivals"] for m in fm.values() if m.get("paper_episode")),
                                   None),
        })
    trade = tradeoff_figure(sweep, paper_rows(sweep_fleet or 1000))
    sweep_decisions, sweep_starts = None, []
    if sweep:
        st = sweep["settings"]
        trained = [a for a in st["alphas"] if st.get("start", {}).get(f"{a:g}", "scratch") != "main"]
        done = [training.read_summary(training.run_files(sweep_contract.alpha_dir(a), sweep_fleet, s).summary)
                for a in trained for s in st.get("training_seeds", [])]
        if done and all(done):
            sweep_decisions = sum(d["state"]["decisions"] for d in done)
        sweep_starts = [{"start": kind, "alphas": ", ".join(f"{a:g}" for a in st["alphas"] if st["start"][f"{a:g}"] == kind)}
                        for kind in ("warm", "main", "scratch") if kind in st.get("start", {}).values()]
    return {
        "title": "Rebalancing results: PPO and the benchmarks",
        "alpha": alpha,
        "model": model,
        "settings": settings,
        "columns": TABLE,
        "fleets": fleets,
        "tradeoff": inline_svg(trade) if trade else None,
        "sweep": sweep,
        "sweep_decisions": sweep_decisions,
        "sweep_starts": sweep_starts,
        "bounds": bounds,
        "fleet_bound": fleet_bound,
        "binned": binned,
        "other": other,
        "backpressure": backpressure_table(readings.read()),
        "replay": replay_section(met),
        "abandonment": abandonment_section(met),
        "observed": observed_waits(waits_contract.read(waits_contract.PATH), met, alpha),
        "footer": f"Generated by reports.report_results from {model.get('source')} data, month {model.get('month')}.",
        "curves": curves.tables({f: {s: {k: (list(x), list(y)) for k, (x, y) in c.items()} for s, c in r.items()}
                                 for f, r in all_runs.items()}, baselines),
    }


def main() -> None:
    load(ReportView)
    context = build_context()
    html = render("results.html.j2", **context)
    with atomic_outputs(REPORT, curves.OUT) as (tmp, tmp_curves):
        tmp.write_text(html)
        tmp_curves.mkdir()
        curves.write(tmp_curves, context["curves"])
    print(f"wrote {REPORT} ({len(html) / 1e6:.1f} MB)", file=sys.stderr)


if __name__ == "__main__":
    run_main(main)
