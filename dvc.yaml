# The pipeline: TLC trips -> calibrated demand model -> simulator evaluation -> reports.
# Each stage is `python -m <package>.<stage>`; it reads its own params.yaml sections (listed under
# `params`) and every stage loads the whole file through `config` (the "params layer" deps below).
# `deps` cover every first-party module a stage imports and every file it reads: tests/test_structure.py
# checks the imports from the source, tests/test_pipeline_e2e.py the files read under `dvc repro`.
# Every output is `persist: true`: DVC would otherwise delete a stage's previous outputs before running
# it, so a failed or killed stage would leave none. The stage itself replaces its whole set of outputs
# as one unit when it succeeds (common/outputs.py), and a failure leaves the previous set in place.
stages:
  download:
    cmd: python -m pipeline.download
    deps:
      - common
      - config
      - pipeline/__init__.py
      - pipeline/schema.py
      - sim/__init__.py
      - sim/schema.py
      - reports/__init__.py
      - reports/schema.py
      - pipeline/download.py
      - pipeline/http.py
      - pipeline/tlc.py
      - pipeline/geo.py
      - pipeline/samplecity
      - paper
    params:
      - seed
      - data.source
      - data.year
      - data.month
      - data.months
      - data.sample_rows
      - data.urls
      - data.local
    outs:
      - data/raw:
          persist: true

  clean:
    cmd: python -m pipeline.clean
    deps:
      - common
      - config
      - pipeline/__init__.py
      - pipeline/schema.py
      - sim/__init__.py
      - sim/schema.py
      - reports/__init__.py
      - reports/schema.py
      - pipeline/clean.py
      - pipeline/tlc.py
      # one month's file, or the directory of one file per month of data.months
      - data/raw/trips.parquet
      - data/raw/taxi_zone_lookup.csv
      - data/raw/manifest.json
    params:
      - borough
      - clean
      # the span of the bins is the pickup window kept; the bins themselves go on to fit in funnel.json
      - demand.bins
    outs:
      - data/clean/trips.parquet:
          persist: true
      - results/clean/funnel.json:
          cache: false
          persist: true
      - results/clean/daily_counts.csv:
          cache: false
          persist: true

  zones:
    cmd: python -m pipeline.zones
    deps:
      - common
      - config
      - pipeline/__init__.py
      - pipeline/schema.py
      - sim/__init__.py
      - sim/schema.py
      - reports/__init__.py
      - reports/schema.py
      - pipeline/zones.py
      - pipeline/tlc.py
      - data/raw/taxi_zones.zip
      - data/raw/taxi_zone_lookup.csv
    params:
      - borough
      - zones
    outs:
      - data/zones/zones.csv:
          cache: false
          persist: true
      - results/zones/summary.json:
          cache: false
          persist: true
      - results/zones/shapes.geojson:
          cache: false
          persist: true

  fit:
    cmd: python -m pipeline.fit
    deps:
      - common
      - config
      - pipeline/__init__.py
      - pipeline/schema.py
      - sim/__init__.py
      - sim/schema.py
      - reports/__init__.py
      - reports/schema.py
      - pipeline/fit.py
      - pipeline/holdout.py
      - data/clean/trips.parquet
      - results/clean/funnel.json
      - data/zones/zones.csv
    params:
      - seed
      - fit
    outs:
      - results/fit/zones.csv:
          cache: false
          persist: true
      - results/fit/daily_means.csv:
          cache: false
          persist: true
      - results/fit/qq.csv:
          persist: true
      - results/fit/selected_zones.json:
          cache: false
          persist: true
      - results/fit/holdout.json:
          cache: false
          persist: true
      - results/fit/bins.csv:
          cache: false
          persist: true

  demand:
    cmd: python -m pipeline.demand
    deps:
      - common
      - config
      - pipeline/__init__.py
      - pipeline/schema.py
      - sim/__init__.py
      - sim/schema.py
      - reports/__init__.py
      - reports/schema.py
      - pipeline/demand.py
      - pipeline/geo.py
      - pipeline/fit.py
      - pipeline/holdout.py
      - data/raw/manifest.json
      - data/clean/trips.parquet
      - data/zones/zones.csv
      - results/fit/selected_zones.json
    params:
      - model
      # (the time bins come with results/fit/selected_zones.json: fit passes on those clean kept)
      # the fit / held-out split of the recorded trips (recorded_trips.parquet), as pipeline/holdout.py
      - fit.holdout_fit_days
    outs:
      - data/model:
          cache: false
          persist: true
      - data/model_alt:
          cache: false
          persist: true

  report_fits:
    cmd: python -m reports.report_fits
    deps:
      - common
      - config
      - pipeline/__init__.py
      - pipeline/schema.py
      - sim/__init__.py
      - sim/schema.py
      - reports/__init__.py
      - reports/schema.py
      - reports/report_fits.py
      - reports/html.py
      - reports/figures.py
      - reports/templates/base.html.j2
      - reports/templates/fits.html.j2
      - pipeline/fit.py
      - pipeline/geo.py
      - pipeline/holdout.py
      - paper
      - results/clean/funnel.json
      - results/clean/daily_counts.csv
      - results/zones/summary.json
      - results/zones/shapes.geojson
      - results/fit/zones.csv
      - results/fit/daily_means.csv
      - results/fit/qq.csv
      - results/fit/selected_zones.json
      - results/fit/holdout.json
      - results/fit/bins.csv
      - data/zones/zones.csv
      - data/model
    params:
      - report
      - fit.min_arrivals
    outs:
      - reports/fits.html:
          cache: false
          persist: true

  train:
    cmd: python -m sim.train
    deps:
      - common
      - config
      - pipeline/__init__.py
      - pipeline/schema.py
      - sim/__init__.py
      - sim/schema.py
      - reports/__init__.py
      - reports/schema.py
      - sim/train.py
      - sim/agent.py
      - sim/objective.py
      - sim/env.py
      - sim/arrivals.py
      - sim/core.py
      - sim/state.py
      - sim/numba_cache.py
      - sim/episode.py
      - sim/runner.py
      - sim/scenario.py
      - sim/fluid.py
      - sim/fleets.py
      - sim/fanout.py
      - sim/seeds.py
      - sim/policies/__init__.py
      - sim/policies/base.py
      - sim/policies/kernels.py
      - sim/policies/maxweight.py
      - sim/policies/backpressure.py
      - sim/policies/proportional.py
      - sim/policies/ppo.py
      - data/model
    params:
      - seed
      - alpha
      - sim.horizon_s
      - sim.rebalance_interval
      - sim.neighbors
      - sim.dispatch_ratio
      - sim.obs_due_intervals
      - sim.patience_s
      - eval.fleets
      - reward
      - ppo.profile
      - ppo.iterations
      - ppo.episodes_per_iteration
      - ppo.epochs
      - ppo.minibatch
      - ppo.lr
      - ppo.checkpoint_every
      - ppo.validation_episodes
      - ppo.device
      - ppo.seeds
      - ray
    outs:
      # persist: a killed run resumes from its checkpoint instead of starting over
      - models/ppo:
          persist: true
      - dvclive/train:
          persist: true
          cache: false

  evaluate:
    cmd: python -m sim.evaluate --alt-model-dir data/model_alt
    deps:
      - common
      - config
      - pipeline/__init__.py
      - pipeline/schema.py
      - sim/__init__.py
      - sim/schema.py
      - reports/__init__.py
      - reports/schema.py
      - sim/evaluate.py
      - sim/agent.py
      - sim/objective.py
      - sim/env.py
      - sim/arrivals.py
      - sim/core.py
      - sim/state.py
      - sim/numba_cache.py
      - sim/episode.py
      - sim/runner.py
      - sim/scenario.py
      - sim/fluid.py
      - sim/fleets.py
      - sim/fanout.py
      - sim/seeds.py
      - sim/replay.py
      - sim/policies
      - paper/results_fleet_1000.csv
      - paper/results_fleet_600.csv
      - data/model
      - data/model_alt
      - models/ppo
    params:
      - seed
      - ppo.seeds
      - ray
      - alpha
      - sim
      - eval
    outs:
      - results/evaluate/metrics.json:
          cache: false
          persist: true
      - results/evaluate/episodes.csv:
          cache: false
          persist: true
      - results/evaluate/sample_paths.npz:
          cache: false
          persist: true
      - results/evaluate/tables:
          cache: false
          persist: true
    metrics:
      # what `dvc exp show` and `dvc metrics diff` list: average wait and EVMT per fleet and policy
      - results/evaluate/summary.json:
          cache: false
          persist: true

  sweep:
    cmd: python -m sim.sweep
    deps:
      - common
      - config
      - pipeline/__init__.py
      - pipeline/schema.py
      - sim/__init__.py
      - sim/schema.py
      - reports/__init__.py
      - reports/schema.py
      - sim/sweep.py
      - sim/train.py
      - sim/evaluate.py
      - sim/agent.py
      - sim/objective.py
      - sim/env.py
      - sim/arrivals.py
      - sim/core.py
      - sim/state.py
      - sim/numba_cache.py
      - sim/episode.py
      - sim/runner.py
      - sim/scenario.py
      - sim/fluid.py
      - sim/fleets.py
      - sim/fanout.py
      - sim/seeds.py
      - sim/replay.py
      - sim/policies
      - data/model
      - models/ppo  # the train stage's policies: the top-level alpha's row, and the fine-tunings' start
    params:
      - seed
      - alpha
      - sim.horizon_s
      - sim.rebalance_interval
      - sim.neighbors
      - sim.dispatch_ratio
      - sim.obs_due_intervals
      - sim.patience_s
      - eval.episodes
      - eval.seed
      - eval.fleets  # the sweep's fleet when ppo.sweep.fleet is null
      - ppo.profile
      - ppo.episodes_per_iteration
      - ppo.epochs
      - ppo.minibatch
      - ppo.lr
      - ppo.checkpoint_every
      - ppo.validation_episodes
      - ppo.device
      - ray
      - ppo.sweep
      - reward
    outs:
      - models/sweep:
          persist: true
      - results/sweep/metrics.json:
          cache: false
          persist: true
    metrics:
      - results/sweep/summary.json:
          cache: false
          persist: true

  report_results:
    cmd: python -m reports.report_results
    deps:
      - common
      - config
      - pipeline/__init__.py
      - pipeline/schema.py
      - sim/__init__.py
      - sim/schema.py
      - reports/__init__.py
      - reports/schema.py
      - reports/report_results.py
      - reports/html.py
      - reports/figures.py
      - reports/templates/base.html.j2
      - reports/templates/results.html.j2
      - sim/fluid.py
      - sim/sweep.py
      - sim/train.py
      - sim/evaluate.py
      - sim/agent.py
      - sim/objective.py
      - sim/env.py
      - sim/arrivals.py
      - sim/core.py
      - sim/state.py
      - sim/numba_cache.py
      - sim/episode.py
      - sim/runner.py
      - sim/scenario.py
      - sim/fleets.py
      - sim/fanout.py
      - sim/seeds.py
      - sim/replay.py
      - sim/policies
      - paper/results_fleet_1000.csv
      - paper/results_fleet_600.csv
      - data/model
      - data/model_alt
      - results/evaluate/metrics.json
      - results/evaluate/episodes.csv
      - results/evaluate/sample_paths.npz
      - results/sweep/metrics.json
      - models/ppo
      - models/sweep
      - dvclive/train
    params:
      - alpha
      - ppo.seeds
      - ray.workers
    outs:
      - reports/results.html:
          cache: false
          persist: true

plots:
  # every (fleet, seed) run's curves: dvclive/train/fleet_<m>/seed_<s>/plots/metrics
  - dvclive/train:
      x: step
