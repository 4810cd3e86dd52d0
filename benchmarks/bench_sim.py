"""Simulator benchmark: simulated seconds per wall second on one core, and the pure-Python reference.

    python benchmarks/bench_sim.py [--json PATH] [--warm-cache] [--repeats N]

Default scenario: the paper-like 20-zone network (the test fixture tests.scenarios.paper_like_scenario:
the paper's distance table, a gravity demand), m = 1000, a 10-hour episode
(36,000 one-second steps), MaxWeight with k = 15. Measured, in one process
pinned to one CPU with NUMBA_NUM_THREADS=1:

* JIT compile time (a fresh numba cache unless --warm-cache);
* one episode end to end (draw the passengers, load, run 360 decisions), and
  the dynamics alone (passengers already drawn: load and run), best of N;
* a batch of 64 episodes (draw all, one batched run);
* cost per decision of each policy: inside the compiled run (episode time minus
  the None policy's, / 360) and through the Python interface (``decide`` on
  the decision states of its own episode);
* one step of the batched vector env (64 episodes, 100 simulated seconds each);
* PPO's evaluation cost (default 2 x 256 networks, one torch thread) per episode-decision, one
  episode at a time and batched over 11 episodes, beside MaxWeight through the same Python path;
* impatient passengers: the dynamics with and without a patience (``sim.patience_s`` =
  600 s) on the same drawn passengers, at m = 1000 and m = 600, best of N each, interleaved;
* own trip times (``Arrivals.trip_time``, what ``eval.replay_trip_time: recorded`` gives): the
  dynamics of the same passengers riding t_ij through the own-time path, and riding a lognormal
  around it (sigma 0.3), beside the plain path, best of N each, interleaved;
* time bins: a 16-hour day of hourly bins (06:00-22:00, a two-peak profile of the same mean
  rate, tests.scenarios.hourly_day): drawing its passengers per bin, beside one bin's draw over
  the same 16 hours, and the dynamics of the day under MaxWeight, best of N;
* the plain pure-Python reference (:mod:`sim.reference`) on the same drawn
  passengers, with a check that it gives identical results.
  ``ratio_vs_reference`` compares like with like (reference time / core
  dynamics time, same passengers); ``ratio_end_to_end_vs_reference`` charges
  the core for drawing its passengers too;
* peak RSS.

This prints measured figures; it is not a test.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ["NUMBA_NUM_THREADS"] = "1"
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")
if "--warm-cache" not in sys.argv:
    os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="bench-sim-numba-")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import resource

import numpy as np

HORIZON, INTERVAL, FLEET, K = 36_000, 100, 1000, 15
PATIENCE_S = 600.0  # mean patience of the with-patience measurement (s)


def _pin_one_core() -> int | None:
    try:
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return cpu
    except (AttributeError, OSError):
        return None


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, help="write the figures to this JSON file")
    ap.add_argument("--warm-cache", action="store_true", help="reuse numba's on-disk cache (compile time ~0)")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--model-dir", type=Path, default=None,
                    help="a demand model directory (e.g. data/model of a fit.top_zones: all run) instead of "
                         "the paper-like test scenario")
    ap.add_argument("--fleet", default=str(FLEET), help="vehicles, or e.g. 1.25x: times the fluid bound")
    args = ap.parse_args(argv)
    cpu = _pin_one_core()

    t0 = time.perf_counter()
    from sim.arrivals import episode_seed_sequence, sample_episode
    from sim.core import BatchSim
    from sim.env import RebalanceVectorEnv
    from common.params import load
    from sim.policies import PolicyConfig
    from sim.schema import ReadingsView
    from sim.policies.registry import BENCHMARKS, make_policy
    from sim.reference import maxweight_reference, run_reference
    from sim.runner import decision_batch, run_compiled, run_episodes
    from tests.scenarios import hourly_day, paper_like_scenario

    import_s = time.perf_counter() - t0
    if args.model_dir is None:
        base = paper_like_scenario(fleet=FLEET)
        label = "paper-like, 20 zones"
    else:
        from sim.scenario import load_model_dir

        base = load_model_dir(args.model_dir)
        label = f"{args.model_dir}, {base.n} zones"
    from sim.fleets import resolve

    fleet = resolve([args.fleet if args.fleet.endswith("x") else int(args.fleet)], base)
    fleet = next(iter(fleet.values()))
    sc = base.with_fleet(fleet)
    sim_params = load(ReadingsView).sim  # the params file's benchmark settings, k capped at this network
    cfg = PolicyConfig(sim=sim_params.model_copy(update={"neighbors": min(K, sc.n - 1)}))
    mw = make_policy("MaxWeight", sc, cfg)
    seed = lambda e: episode_seed_sequence(0, e)

    # JIT: the first episode of each compiled path pays for compilation.
    t0 = time.perf_counter()
    tiny = sc
    warm = [sample_episode(tiny.lam, 200, seed(0))]
    for name in ("MaxWeight", "BackPressure", "Proportional", "None"):
        run_episodes(tiny, make_policy(name, tiny, cfg), warm, 200, INTERVAL)
    run_episodes(tiny, mw, warm, 200, INTERVAL, compiled=False)
    venv = RebalanceVectorEnv(64, scenario=sc, neighbors=K)
    venv.reset(seed=0)
    venv.step(np.zeros((64, sc.n), np.int64))
    compile_s = time.perf_counter() - t0

    # One episode, end to end and dynamics only. Like every consumer (evaluate, the vector env),
    # the benchmark reuses one BatchSim: an episode is load + run.
    arr0 = sample_episode(sc.lam, HORIZON, seed(0))
    sim1 = BatchSim(sc, 1, HORIZON, INTERVAL)

    def one_episode():
        sim1.load(0, sample_episode(sc.lam, HORIZON, seed(1)))
        run_compiled(sim1, mw)

    def dynamics_only(policy=mw):
        sim1.load(0, arr0)
        run_compiled(sim1, policy)

    single_s = best_of(one_episode, args.repeats)
    dyn_s = best_of(dynamics_only, args.repeats)
    sample_s = best_of(lambda: sample_episode(sc.lam, HORIZON, seed(1)), args.repeats)

    # Impatient passengers: the same passengers with and without a patience each, same policy. The two
    # are timed alternately, so that a slow spell of a shared machine hits both.
    impatient = sample_episode(sc.lam, HORIZON, seed(0), PATIENCE_S)
    patience = {"patience_s": PATIENCE_S}
    for m in (fleet, round(0.6 * fleet)):
        scm = sc.with_fleet(m)
        polm, simm = make_policy("MaxWeight", scm, cfg), BatchSim(scm, 1, HORIZON, INTERVAL)

        def run_with(arr, simm=simm, polm=polm):
            simm.load(0, arr)
            run_compiled(simm, polm)

        plain_t, patient_t = [], []
        for _ in range(args.repeats):
            plain_t.append(best_of(lambda: run_with(arr0), 1))
            patient_t.append(best_of(lambda: run_with(impatient), 1))
        run_with(impatient)
        simm.check_invariants(0)
        res = simm.result(0)
        patience[str(m)] = {
            "without_sim_s_per_s": HORIZON / min(plain_t), "with_sim_s_per_s": HORIZON / min(patient_t),
            "with_over_without_time": min(patient_t) / min(plain_t), "abandoned": res.abandoned,
            "abandon_rate": res.abandon_rate}

    # Own trip times: the same passengers with t_ij as their own trip time (identical results, tested
    # in tests/test_trip_times.py) and with noisy ones, against the plain path, interleaved as above.
    own_tt = sc.tt[arr0.origin, arr0.dest]
    noisy = np.maximum(1, np.rint(own_tt * np.random.default_rng(0).lognormal(0.0, 0.3, arr0.count))).astype(np.int64)
    sim_own = BatchSim(sc, 1, HORIZON, INTERVAL, max_trip_s=int(noisy.max()))
    own_runs = {"plain": arr0, "own_t_ij": arr0._replace(trip_time=own_tt), "own_noisy": arr0._replace(trip_time=noisy)}
    own_t: dict[str, list[float]] = {k: [] for k in own_runs}

    def run_own(arr):
        sim_own.load(0, arr)
        run_compiled(sim_own, mw)

    for _ in range(args.repeats):
        for key, arr in own_runs.items():
            own_t[key].append(best_of(lambda arr=arr: run_own(arr), 1))
    trip_times = {f"{k}_sim_s_per_s": HORIZON / min(v) for k, v in own_t.items()}
    trip_times["own_over_plain_time"] = min(own_t["own_t_ij"]) / min(own_t["plain"])

    # Time bins: a day of 16 hourly bins, drawn bin by bin (sim/arrivals.py), and its dynamics.
    day = hourly_day(sc)
    day_s = day.span_s
    draw_day_s = best_of(lambda: sample_episode(day, day_s, seed(1)), args.repeats)
    draw_day_one_bin_s = best_of(lambda: sample_episode(sc.lam, day_s, seed(1)), args.repeats)
    arr_day = sample_episode(day, day_s, seed(0))
    sim_day, mw_day = BatchSim(day, 1, day_s, INTERVAL), make_policy("MaxWeight", day, cfg)

    def day_dynamics():
        sim_day.load(0, arr_day)
        run_compiled(sim_day, mw_day)

    # The same passengers on the one-bin network: what keeping each passenger's wait (for the waits
    # per bin) costs the dynamics.
    sim_flat, mw_flat = BatchSim(sc, 1, day_s, INTERVAL), make_policy("MaxWeight", sc, cfg)

    def flat_dynamics():
        sim_flat.load(0, arr_day)
        run_compiled(sim_flat, mw_flat)

    day_dyn_s, flat_dyn_s = [], []
    for _ in range(args.repeats):  # alternately, so that a slow spell of a shared machine hits both
        day_dyn_s.append(best_of(day_dynamics, 1))
        flat_dyn_s.append(best_of(flat_dynamics, 1))
    day_dyn_s, flat_dyn_s = min(day_dyn_s), min(flat_dyn_s)
    sim_day.check_invariants(0)
    bins = {"bins": day.n_bins, "horizon_s": day_s, "arrivals_per_episode": int(arr_day.count),
            "sample_arrivals_s": draw_day_s, "sample_arrivals_one_bin_same_horizon_s": draw_day_one_bin_s,
            "dynamics_only_s": day_dyn_s, "dynamics_only_sim_s_per_s": day_s / day_dyn_s,
            "same_passengers_one_bin_dynamics_s": flat_dyn_s}

    # A batch of 64 episodes.
    sim64 = BatchSim(sc, 64, HORIZON, INTERVAL)

    def batch64():
        sim64.reset([sample_episode(sc.lam, HORIZON, seed(e)) for e in range(64)])
        run_compiled(sim64, mw)

    batch_s = best_of(batch64, max(2, args.repeats // 3))

    # Cost per decision of each policy.
    none_s = best_of(lambda: dynamics_only(make_policy("None", sc, cfg)), args.repeats)
    decisions = HORIZON // INTERVAL
    per_decision = {}
    sparse = dataclasses.replace(cfg, sim=cfg.sim.model_copy(update={"costsensitive_pairs": "surplus_to_short"}))
    variants = [(name, make_policy(name, sc, cfg)) for name in BENCHMARKS]
    variants.append(("CostSensitive (surplus_to_short)", make_policy("CostSensitive", sc, sparse)))
    for name, pol in variants:
        entry = {}
        if pol.kernel is not None:
            t = best_of(lambda pol=pol: dynamics_only(pol), args.repeats)
            entry["in_kernel_us"] = max(t - none_s, 0.0) / decisions * 1e6
        s = BatchSim(sc, 1, HORIZON, INTERVAL, capacity=arr0.count)
        # Twice, timing the second: the first compiles (or loads) what this path alone uses.
        for _ in range(2):
            pol.reset()
            s.load(0, arr0)
            spent = 0.0
            while not s.done.all():
                db = decision_batch(s, max(3, getattr(pol, "due_intervals", 0)))
                t0 = time.perf_counter()
                y = pol.decide_batch(db)
                spent += time.perf_counter() - t0
                s.step(y)
        entry["python_interface_us"] = spent / decisions * 1e6
        if pol.diagnostics():
            entry["diagnostics"] = pol.diagnostics()
        per_decision[name] = entry

    # PPO (the default 2 x 256 networks, untrained: the cost does not depend on the weights) evaluated
    # one episode at a time and batched over the evaluation's 11 episodes (10 Poisson + the paper's),
    # against MaxWeight through the same path; per episode-decision, simulation included.
    import torch

    from sim.ppo.agent import Agent
    from sim.env import Encoding
    from sim.policies.ppo import PPO

    torch.manual_seed(0)
    enc = Encoding(sc, 10.0, K, 0.5, 3, INTERVAL, "max_row_sum", "arrival_share", horizon_s=HORIZON)
    ppo = PPO.from_agent(Agent(enc.obs_dim, enc.n, int(enc.single_action_space.nvec[0])), None, enc)
    arr11 = [sample_episode(sc.lam, HORIZON, seed(e)) for e in range(11)]
    ppo_eval = {}
    for name, pol in (("PPO", ppo), ("MaxWeight", mw)):
        for b in (1, 11):
            t = best_of(lambda pol=pol, b=b: run_episodes(sc, pol, arr11[:b], HORIZON, INTERVAL, compiled=False),
                        max(2, args.repeats // 3))
            ppo_eval[f"{name}_batch{b}_us_per_decision"] = t / (b * decisions) * 1e6
    ppo_eval["ratio_batch11"] = ppo_eval["PPO_batch11_us_per_decision"] / ppo_eval["MaxWeight_batch11_us_per_decision"]
    ppo_eval["ratio_batch11_vs_maxweight_batch1"] = (ppo_eval["PPO_batch11_us_per_decision"]
                                                     / ppo_eval["MaxWeight_batch1_us_per_decision"])

    # The batched vector env, one step (64 decisions, 64 x 100 simulated seconds).
    acts = np.random.default_rng(0).integers(0, K + 1, (64, sc.n))
    venv.reset(seed=0)
    t0 = time.perf_counter()
    steps = 60
    for _ in range(steps):
        venv.step(acts)
    venv_step_s = (time.perf_counter() - t0) / steps

    # The pure-Python reference on the same passengers (best of 3, like the core's best of N).
    ref_times = []
    for _ in range(3):
        t0 = time.perf_counter()
        ref = run_reference(sc, arr0, maxweight_reference(mw.nbr), HORIZON, INTERVAL)
        ref_times.append(time.perf_counter() - t0)
    ref_s = min(ref_times)
    core = run_episodes(sc, mw, [arr0], HORIZON, INTERVAL)[0]
    identical = all(ref[k] == getattr(core, k) for k in (
        "arrivals", "served", "waiting_at_end", "total_wait_s", "served_wait_s", "rebalance_trips"))

    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out = {
        "scenario": f"{label}, m = {fleet}, 10 h, MaxWeight (k = {min(K, sc.n - 1)})",
        "cpu_pinned": cpu,
        "arrivals_per_episode": int(arr0.count),
        "import_s": import_s,
        "compile_s": compile_s,
        "compile_cache": "warm" if args.warm_cache else "cold (fresh numba cache)",
        "single_episode_s": single_s,
        "single_episode_sim_s_per_s": HORIZON / single_s,
        "single_episode_dynamics_only_s": dyn_s,
        "dynamics_only_sim_s_per_s": HORIZON / dyn_s,
        "sample_arrivals_s": sample_s,
        "batch64_s": batch_s,
        "batch64_sim_s_per_s": 64 * HORIZON / batch_s,
        "vector_env_step_64_ms": venv_step_s * 1e3,
        "vector_env_decisions_per_s": 64 / venv_step_s,
        "reference_s": ref_s,
        "reference_sim_s_per_s": HORIZON / ref_s,
        # like for like: both simulate the same, already drawn passengers under MaxWeight
        "ratio_vs_reference": ref_s / dyn_s,
        # the core also drawing its passengers, the reference not
        "ratio_end_to_end_vs_reference": ref_s / single_s,
        "reference_identical": identical,
        "policy_cost_per_decision_us": per_decision,
        "ppo_evaluation": ppo_eval,
        "patience": patience,
        "trip_times": trip_times,
        "time_bins": bins,
        "peak_rss_mib": peak_mib,
        "targets": {"sim_s_per_s": 1_000_000, "ratio_vs_reference": 100},
    }
    print(f"scenario: {out['scenario']}; {arr0.count} arrivals; pinned to CPU {cpu}; NUMBA_NUM_THREADS=1")
    print(f"import {import_s:.2f} s, JIT compile {compile_s:.1f} s ({out['compile_cache']})")
    print(f"one episode end to end : {single_s * 1e3:7.2f} ms  -> {HORIZON / single_s:12,.0f} sim-s per s")
    print(f"  dynamics only        : {dyn_s * 1e3:7.2f} ms  -> {HORIZON / dyn_s:12,.0f} sim-s per s "
          f"(drawing the passengers: {sample_s * 1e3:.2f} ms)")
    print(f"batch of 64 episodes   : {batch_s * 1e3:7.1f} ms  -> {64 * HORIZON / batch_s:12,.0f} sim-s per s")
    print(f"vector env step (B=64) : {venv_step_s * 1e3:7.2f} ms  -> {64 / venv_step_s:12,.0f} decisions per s")
    print(f"pure-Python reference  : {ref_s * 1e3:7.0f} ms  -> {HORIZON / ref_s:12,.0f} sim-s per s; "
          f"identical results: {identical}")
    print(f"speed-up vs reference  : {ref_s / dyn_s:7.1f}x like for like (same drawn passengers), "
          f"{ref_s / single_s:.1f}x with the core also drawing them")
    print("cost per decision (us) : policy        in kernel   via decide()")
    for name, e in per_decision.items():
        k = f"{e['in_kernel_us']:9.2f}" if "in_kernel_us" in e else "        -"
        print(f"                         {name:<13} {k}   {e['python_interface_us']:10.2f}")
    for m in (fleet, round(0.6 * fleet)):
        e = patience[str(m)]
        print(f"patience {PATIENCE_S:g} s, m = {m:<5}: {e['with_sim_s_per_s']:12,.0f} sim-s per s with, "
              f"{e['without_sim_s_per_s']:12,.0f} without (x{e['with_over_without_time']:.2f} the time; "
              f"{e['abandoned']} abandoned, {100 * e['abandon_rate']:.1f}%)")
    print(f"own trip times         : {trip_times['own_t_ij_sim_s_per_s']:12,.0f} sim-s per s riding t_ij through "
          f"the own-time path, {trip_times['own_noisy_sim_s_per_s']:12,.0f} riding noisy times, "
          f"{trip_times['plain_sim_s_per_s']:12,.0f} plain (x{trip_times['own_over_plain_time']:.2f} the time)")
    print(f"time bins, {bins['bins']} hourly : drawing a {day_s // 3600} h day {draw_day_s * 1e3:.2f} ms "
          f"({draw_day_one_bin_s * 1e3:.2f} ms for one bin over the same hours); dynamics "
          f"{day_dyn_s * 1e3:.2f} ms -> {day_s / day_dyn_s:12,.0f} sim-s per s ({arr_day.count} arrivals; "
          f"{flat_dyn_s * 1e3:.2f} ms for the same passengers without bins)")
    print("PPO evaluation (us per episode-decision, simulation included, Python path):")
    for b in (1, 11):
        print(f"  batch of {b:>2}: PPO {ppo_eval[f'PPO_batch{b}_us_per_decision']:8.1f}, "
              f"MaxWeight {ppo_eval[f'MaxWeight_batch{b}_us_per_decision']:8.1f}")
    print(f"  PPO batched over 11 episodes: {ppo_eval['ratio_batch11']:.1f}x MaxWeight batched alike, "
          f"{ppo_eval['ratio_batch11_vs_maxweight_batch1']:.1f}x MaxWeight one episode at a time")
    print(f"peak RSS               : {peak_mib:.0f} MiB")
    ok = out["single_episode_sim_s_per_s"] >= 1e6 and out["ratio_vs_reference"] >= 100 and identical
    print(f"targets (>= 1,000,000 sim-s per s end to end, >= 100x the reference like for like, identical): "
          f"{'met' if ok else 'NOT met'}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return out


if __name__ == "__main__":
    main()
