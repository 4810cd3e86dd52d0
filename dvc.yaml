# The pipeline: TLC trips -> calibrated demand model -> simulator evaluation -> reports.
# Each stage is `python -m <package>.<stage>` and reads its own params.yaml section
# plus the shared top-level keys it names here.
stages:
  download:
    cmd: python -m pipeline.download
    deps:
      - pipeline/download.py
      - pipeline/http.py
      - pipeline/samplecity.py
      - pipeline/geo.py
      - pipeline/paperdata
      - pipeline/params.py
      - pipeline/io.py
    params:
      - seed
      - data.source
      - data.year
      - data.month
      - data.sample_rows
      - data.urls
      - data.local
    outs:
      - data/raw

  clean:
    cmd: python -m pipeline.clean
    deps:
      - pipeline/clean.py
      - pipeline/tlc.py
      - pipeline/params.py
      - pipeline/io.py
      - data/raw/trips.parquet
      - data/raw/taxi_zone_lookup.csv
      - data/raw/manifest.json
    params:
      - borough
      - clean
    outs:
      - data/clean/trips.parquet
      - results/clean/funnel.json:
          cache: false
      - results/clean/daily_counts.csv:
          cache: false

  zones:
    cmd: python -m pipeline.zones
    deps:
      - pipeline/zones.py
      - pipeline/tlc.py
      - pipeline/params.py
      - pipeline/io.py
      - reports/figures.py
      - data/raw/taxi_zones.zip
      - data/raw/taxi_zone_lookup.csv
    params:
      - borough
      - zones
    outs:
      - data/zones/zones.csv:
          cache: false
      - results/zones/summary.json:
          cache: false
      - results/zones/zone_map.svg:
          cache: false

  fit:
    cmd: python -m pipeline.fit
    deps:
      - pipeline/fit.py
      - pipeline/params.py
      - pipeline/io.py
      - data/clean/trips.parquet
      - results/clean/funnel.json
      - data/zones/zones.csv
    params:
      - seed
      - fit
    outs:
      - results/fit/zones.csv:
          cache: false
      - results/fit/daily_means.csv:
          cache: false
      - results/fit/qq.csv
      - results/fit/selected_zones.json:
          cache: false

  demand:
    cmd: python -m pipeline.demand
    deps:
      - pipeline/demand.py
      - pipeline/geo.py
      - pipeline/params.py
      - pipeline/io.py
      - data/raw/manifest.json
      - data/clean/trips.parquet
      - data/zones/zones.csv
      - results/fit/selected_zones.json
    params:
      - model
    outs:
      - data/model:
          cache: false

  report_fits:
    cmd: python -m pipeline.report_fits
    deps:
      - pipeline/report_fits.py
      - reports/html.py
      - reports/figures.py
      - reports/templates/base.html.j2
      - reports/templates/fits.html.j2
      - pipeline/paperdata
      - results/clean/funnel.json
      - results/clean/daily_counts.csv
      - results/zones/summary.json
      - results/zones/zone_map.svg
      - results/fit/zones.csv
      - results/fit/daily_means.csv
      - results/fit/qq.csv
      - results/fit/selected_zones.json
      - data/model
    params:
      - report
    outs:
      - reports/fits.html:
          cache: false

  train:
    cmd: python -m sim.ppo
    deps:
      - sim/ppo.py
      - sim/env.py
      - sim/arrivals.py
      - sim/core.py
      - sim/runner.py
      - sim/scenario.py
      - sim/policies
      - pipeline/params.py
      - data/model/zones.csv
      - data/model/arrival_rate_per_s.csv
      - data/model/travel_time_s.csv
      - data/model/distance_miles.csv
      - data/model/model.json
    params:
      - seed
      - alpha
      - sim.horizon_s
      - sim.rebalance_interval
      - sim.neighbors
      - sim.dispatch_ratio
      - sim.obs_due_intervals
      - eval.fleets
      - ppo.profile
      - ppo.iterations
      - ppo.episodes_per_iteration
      - ppo.epochs
      - ppo.minibatch
      - ppo.lr
      - ppo.checkpoint_every
      - ppo.validation_episodes
    outs:
      # persist: a killed run resumes from its checkpoint instead of starting over
      - models/ppo:
          persist: true
      - dvclive/train:
          persist: true
          cache: false

  evaluate:
    cmd: python -m sim.evaluate --ppo-dir models/ppo
    deps:
      - models/ppo
      - sim/ppo.py
      - sim/env.py
      - sim/__init__.py
      - sim/arrivals.py
      - sim/core.py
      - sim/runner.py
      - sim/scenario.py
      - sim/evaluate.py
      - sim/policies
      - pipeline/params.py
      - pipeline/io.py
      - pipeline/paperdata/results_fleet_1000.csv
      - pipeline/paperdata/results_fleet_600.csv
      - data/model/zones.csv
      - data/model/arrival_rate_per_s.csv
      - data/model/travel_time_s.csv
      - data/model/distance_miles.csv
      - data/model/model.json
    params:
      - alpha
      - sim
      - eval
    outs:
      - results/evaluate/episodes.csv:
          cache: false
      - results/evaluate/sample_paths.npz:
          cache: false
      - results/evaluate/tables:
          cache: false
    metrics:
      - results/evaluate/metrics.json:
          cache: false
      - results/evaluate/summary.json:  # the headline numbers dvc exp show lists per experiment
          cache: false

  sweep:
    cmd: python -m sim.sweep
    deps:
      - sim/sweep.py
      - sim/ppo.py
      - sim/env.py
      - sim/evaluate.py
      - sim/arrivals.py
      - sim/core.py
      - sim/runner.py
      - sim/scenario.py
      - sim/policies
      - pipeline/params.py
      - data/model/zones.csv
      - data/model/arrival_rate_per_s.csv
      - data/model/travel_time_s.csv
      - data/model/distance_miles.csv
      - data/model/model.json
    params:
      - seed
      - sim.horizon_s
      - sim.rebalance_interval
      - sim.neighbors
      - sim.dispatch_ratio
      - sim.obs_due_intervals
      - eval.episodes
      - eval.seed
      - ppo.profile
      - ppo.episodes_per_iteration
      - ppo.epochs
      - ppo.minibatch
      - ppo.lr
      - ppo.checkpoint_every
      - ppo.validation_episodes
      - ppo.sweep
    outs:
      - models/sweep:
          persist: true
      - results/sweep/metrics.json:
          cache: false

  report_results:
    cmd: python -m reports.report_results
    deps:
      - reports/report_results.py
      - reports/html.py
      - reports/figures.py
      - reports/templates/base.html.j2
      - reports/templates/results.html.j2
      - sim/fluid.py
      - sim/scenario.py
      - sim/sweep.py
      - pipeline/paperdata/results_fleet_1000.csv
      - pipeline/paperdata/results_fleet_600.csv
      - data/model
      - results/evaluate/metrics.json
      - results/evaluate/sample_paths.npz
      - results/sweep/metrics.json
      - models/ppo
      - dvclive/train
    params:
      - alpha
      - ppo.workers
    outs:
      - reports/results.html:
          cache: false

plots:
  - dvclive/train/fleet_1000/plots/metrics:
      x: step
  - dvclive/train/fleet_600/plots/metrics:
      x: step
