# The pipeline: TLC trips -> calibrated demand model -> simulator evaluation -> reports.
# Each stage is `python -m <package>.<stage>`; it reads the params.yaml keys listed under `params` and
# nothing else of the file. `deps` cover every first-party module a stage imports and every file it reads
# (tests/common/test_structure.py checks the imports from the source, the end-to-end tests the files read
# under `dvc repro`): a data stage depends on common/ and pipeline/ only, a simulator stage on common/ and
# sim/, a report on common/ and reports/. Every output is `persist: true`: DVC would otherwise delete a
# stage's previous outputs before running it, so a failed or killed stage would leave none. The stage
# itself replaces its whole set of outputs as one unit when it succeeds (common/outputs.py).
stages:
  download:
    cmd: python -m pipeline.download
    deps:
      - common/__init__.py
      - common/errors.py
      - common/io.py
      - common/outputs.py
      - common/params.py
      - common/paths.py
      - common/contracts/__init__.py
      - common/contracts/demand_model.py
      - pipeline/__init__.py
      - pipeline/download.py
      - pipeline/fhvhv.py
      - pipeline/geo.py
      - pipeline/http.py
      - pipeline/samplecity/__init__.py
      - pipeline/samplecity/dates.py
      - pipeline/samplecity/demand.py
      - pipeline/samplecity/funnel.py
      - pipeline/samplecity/geometry.py
      - pipeline/samplecity/hvfhv.py
      - pipeline/samplecity/lookup.py
      - pipeline/samplecity/month.py
      - pipeline/samplecity/paper.py
      - pipeline/samplecity/plan.py
      - pipeline/samplecity/profile.py
      - pipeline/samplecity/shapefile.py
      - pipeline/samplecity/trips.py
      - pipeline/schema.py
      - pipeline/tlc.py
      - paper
    params:
      - seed
      - data.source
      - data.service
      - data.year
      - data.month
      - data.months
      - data.sample_rows
      - data.sample_rows_fhvhv
      - data.urls
      - data.local
    outs:
      - data/raw:
          persist: true

  clean:
    cmd: python -m pipeline.clean
    deps:
      - common/__init__.py
      - common/errors.py
      - common/io.py
      - common/outputs.py
      - common/params.py
      - common/paths.py
      - common/contracts/__init__.py
      - common/contracts/demand_model.py
      - common/contracts/modelling_set.py
      - common/contracts/waits.py
      - pipeline/__init__.py
      - pipeline/clean.py
      - pipeline/clean_fhvhv.py
      - pipeline/fhvhv.py
      - pipeline/rules.py
      - pipeline/schema.py
      - pipeline/tlc.py
      - pipeline/waits.py
      # one month's file, or the directory of one file per month of data.months
      - data/raw/trips.parquet
      - data/raw/taxi_zone_lookup.csv
      - data/raw/manifest.json
    params:
      - borough
      - clean
      # the span of the bins is the pickup window kept; the bins go on to fit in funnel.json
      - demand.bins
      # the arrival clock: the modelling set's pickup is the request time with request
      - demand.arrival_time
    outs:
      - data/clean/trips.parquet:
          persist: true
      - results/clean/funnel.json:
          cache: false
          persist: true
      - results/clean/daily_counts.csv:
          cache: false
          persist: true
      # the wait to pickup per zone with demand.arrival_time: request (common/contracts/waits.py)
      - results/clean/waits.json:
          cache: false
          persist: true

  zones:
    cmd: python -m pipeline.zones
    deps:
      - common/__init__.py
      - common/errors.py
      - common/io.py
      - common/outputs.py
      - common/params.py
      - common/paths.py
      - common/contracts/__init__.py
      - common/contracts/demand_model.py
      - common/contracts/fits.py
      - pipeline/__init__.py
      - pipeline/geo.py
      - pipeline/schema.py
      - pipeline/tlc.py
      - pipeline/zones.py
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
      - results/zones/distances.csv:
          cache: false
          persist: true

  fit:
    cmd: python -m pipeline.fit
    deps:
      - common/__init__.py
      - common/errors.py
      - common/io.py
      - common/outputs.py
      - common/params.py
      - common/paths.py
      - common/contracts/__init__.py
      - common/contracts/demand_model.py
      - common/contracts/fits.py
      - pipeline/__init__.py
      - pipeline/fit.py
      - pipeline/holdout.py
      - pipeline/schema.py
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
      - common/__init__.py
      - common/errors.py
      - common/io.py
      - common/outputs.py
      - common/params.py
      - common/paths.py
      - common/contracts/__init__.py
      - common/contracts/demand_model.py
      - common/contracts/fits.py
      - common/contracts/modelling_set.py
      - pipeline/__init__.py
      - pipeline/demand.py
      - pipeline/fit.py
      - pipeline/geo.py
      - pipeline/holdout.py
      - pipeline/schema.py
      - data/raw/manifest.json
      - data/clean/trips.parquet
      - data/zones/zones.csv
      - results/fit/selected_zones.json
      # the service and arrival clock of the trips, for model.json (common/contracts/modelling_set.py)
      - results/clean/funnel.json
    params:
      - model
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
      - common/__init__.py
      - common/errors.py
      - common/io.py
      - common/outputs.py
      - common/params.py
      - common/paths.py
      - common/contracts/__init__.py
      - common/contracts/demand_model.py
      - common/contracts/fits.py
      - common/contracts/modelling_set.py
      - common/contracts/waits.py
      - reports/__init__.py
      - reports/figures.py
      - reports/html.py
      - reports/report_fits.py
      - reports/schema.py
      - reports/templates/base.html.j2
      - reports/templates/fits.html.j2
      - paper
      - results/clean/funnel.json
      - results/clean/daily_counts.csv
      - results/clean/waits.json
      - results/zones/summary.json
      - results/zones/shapes.geojson
      - results/zones/distances.csv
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
    outs:
      - reports/fits.html:
          cache: false
          persist: true

  train:
    cmd: python -m sim.train
    deps:
      - common/__init__.py
      - common/errors.py
      - common/io.py
      - common/machine.py
      - common/outputs.py
      - common/params.py
      - common/paths.py
      - common/contracts/__init__.py
      - common/contracts/curves.py
      - common/contracts/demand_model.py
      - common/contracts/sweep.py
      - common/contracts/training.py
      - sim/__init__.py
      - sim/arrivals.py
      - sim/core.py
      - sim/env.py
      - sim/episode.py
      - sim/fanout.py
      - sim/fleets.py
      - sim/fluid.py
      - sim/jit.py
      - sim/objective.py
      - sim/policies/__init__.py
      - sim/policies/base.py
      - sim/policies/kernels.py
      - sim/policies/maxweight.py
      - sim/policies/ppo.py
      - sim/ppo/__init__.py
      - sim/ppo/actor.py
      - sim/ppo/agent.py
      - sim/ppo/algorithm.py
      - sim/ppo/checkpoint.py
      - sim/ppo/jobs.py
      - sim/ppo/rollout.py
      - sim/ppo/settings.py
      - sim/ppo/validation.py
      - sim/runner.py
      - sim/scenario.py
      - sim/schema.py
      - sim/seeds.py
      - sim/state.py
      - sim/train.py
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
      - ppo.profiles
      - ppo.iterations
      - ppo.episodes_per_iteration
      - ppo.epochs
      - ppo.minibatch
      - ppo.lr
      - ppo.anneal_lr
      - ppo.gamma
      - ppo.gae_lambda
      - ppo.clip_coef
      - ppo.clip_value
      - ppo.ent_coef
      - ppo.vf_coef
      - ppo.max_grad_norm
      - ppo.architecture
      - ppo.hidden
      - ppo.layers
      - ppo.zone_hidden
      - ppo.zone_embed
      - ppo.norm_obs
      - ppo.norm_reward
      - ppo.reward_memory
      - ppo.checkpoint_every
      - ppo.validation_episodes
      - ppo.validation_seed
      - ppo.seeds
      - ppo.device
      - ray
    outs:
      # persist: a killed run resumes from its checkpoint instead of starting over
      - models/ppo:
          persist: true
      - dvclive/train:
          cache: false
          persist: true

  evaluate:
    cmd: python -m sim.evaluate --alt-model-dir data/model_alt
    deps:
      - common/__init__.py
      - common/errors.py
      - common/io.py
      - common/machine.py
      - common/outputs.py
      - common/params.py
      - common/paths.py
      - common/contracts/__init__.py
      - common/contracts/demand_model.py
      - common/contracts/evaluation.py
      - common/contracts/modelling_set.py
      - common/contracts/training.py
      - common/paper.py
      - sim/__init__.py
      - sim/arrivals.py
      - sim/core.py
      - sim/env.py
      - sim/episode.py
      - sim/evaluate.py
      - sim/evaluation/__init__.py
      - sim/evaluation/across_seeds.py
      - sim/evaluation/metrics.py
      - sim/evaluation/running.py
      - sim/fanout.py
      - sim/fleets.py
      - sim/fluid.py
      - sim/jit.py
      - sim/objective.py
      - sim/policies
      - sim/ppo/__init__.py
      - sim/ppo/actor.py
      - sim/ppo/agent.py
      - sim/ppo/checkpoint.py
      - sim/ppo/rollout.py
      - sim/replay.py
      - sim/runner.py
      - sim/scenario.py
      - sim/schema.py
      - sim/seeds.py
      - sim/state.py
      - paper/results_fleet_1000.csv
      - paper/results_fleet_600.csv
      - data/model
      - data/model_alt
      - models/ppo
    params:
      - seed
      - alpha
      - sim
      - eval
      - ppo.profile
      - ppo.profiles
      - ppo.seeds
      - ray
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
      - common/__init__.py
      - common/errors.py
      - common/io.py
      - common/machine.py
      - common/outputs.py
      - common/params.py
      - common/paths.py
      - common/contracts/__init__.py
      - common/contracts/curves.py
      - common/contracts/demand_model.py
      - common/contracts/evaluation.py
      - common/contracts/sweep.py
      - common/contracts/training.py
      - sim/__init__.py
      - sim/arrivals.py
      - sim/core.py
      - sim/env.py
      - sim/episode.py
      - sim/evaluation/__init__.py
      - sim/evaluation/across_seeds.py
      - sim/evaluation/metrics.py
      - sim/evaluation/running.py
      - sim/fanout.py
      - sim/fleets.py
      - sim/fluid.py
      - sim/jit.py
      - sim/objective.py
      - sim/policies
      - sim/ppo/__init__.py
      - sim/ppo/actor.py
      - sim/ppo/agent.py
      - sim/ppo/algorithm.py
      - sim/ppo/checkpoint.py
      - sim/ppo/jobs.py
      - sim/ppo/rollout.py
      - sim/ppo/settings.py
      - sim/ppo/validation.py
      - sim/runner.py
      - sim/scenario.py
      - sim/schema.py
      - sim/seeds.py
      - sim/state.py
      - sim/sweep.py
      - sim/train.py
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
      - sim.invalid_action
      - eval.episodes
      - eval.seed
      - eval.fleets  # the sweep's fleet when ppo.sweep.fleet is null
      - reward
      - ppo
      - ray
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

  readings:
    cmd: python -m sim.readings
    deps:
      - common/__init__.py
      - common/errors.py
      - common/io.py
      - common/outputs.py
      - common/params.py
      - common/paths.py
      - common/contracts/__init__.py
      - common/contracts/demand_model.py
      - common/contracts/readings.py
      - sim/__init__.py
      - sim/arrivals.py
      - sim/core.py
      - sim/episode.py
      - sim/fleets.py
      - sim/fluid.py
      - sim/jit.py
      - sim/policies/__init__.py
      - sim/policies/backpressure.py
      - sim/policies/base.py
      - sim/policies/kernels.py
      - sim/readings.py
      - sim/runner.py
      - sim/scenario.py
      - sim/schema.py
      - sim/state.py
      - data/model
    params:
      - sim.horizon_s
      - sim.rebalance_interval
      - sim.neighbors
      - sim.backpressure_scale_miles
      - sim.backpressure_pull
      - sim.backpressure_f
      - eval.fleets
    outs:
      - results/readings/backpressure.json:
          cache: false
          persist: true

  report_results:
    cmd: python -m reports.report_results
    deps:
      - common/__init__.py
      - common/errors.py
      - common/io.py
      - common/outputs.py
      - common/params.py
      - common/paths.py
      - common/contracts/__init__.py
      - common/contracts/curves.py
      - common/contracts/evaluation.py
      - common/contracts/readings.py
      - common/contracts/sweep.py
      - common/contracts/training.py
      - common/contracts/waits.py
      - common/paper.py
      - reports/__init__.py
      - reports/figures.py
      - reports/html.py
      - reports/report_results.py
      - reports/schema.py
      - reports/templates/base.html.j2
      - reports/templates/results.html.j2
      - paper/results_fleet_1000.csv
      - paper/results_fleet_600.csv
      - results/evaluate/metrics.json
      - results/evaluate/episodes.csv
      - results/evaluate/sample_paths.npz
      - results/sweep/metrics.json
      - results/readings/backpressure.json
      # the observed wait to pickup, beside the simulated waits (on the HVFHV request clock)
      - results/clean/waits.json
      - models/ppo
      - models/sweep
      - dvclive/train
    params:
      - report
    outs:
      - reports/results.html:
          cache: false
          persist: true
      # the training curves of every seed in two tables (common/contracts/curves.py), for the plots below
      - reports/curves:
          cache: false
          persist: true

# `dvc plots show`: one chart per curve, a row per fleet, a line per training seed (the templates
# .dvc/plots/seeds.json and seeds_log.json, its log-scale twin); each run's own logs stay in dvclive/train/fleet_<m>/seed_<s>/plots/metrics.
plots:
  - validation wait:
      template: seeds_log
      x: iteration
      y:
        reports/curves/validation.tsv: val_avg_wait_min
      title: Greedy policy on the validation episodes, MaxWeight's level beside it
      y_label: average wait (min)
  - validation wait by wall time:
      template: seeds_log
      x: elapsed_s
      y:
        logs/train/validation_by_wall_time.tsv: val_avg_wait_min
      title: The same against the training's wall time (this machine's runs)
      x_label: training wall time (s)
      y_label: average wait (min)
  - validation EVMT:
      template: seeds
      x: iteration
      y:
        reports/curves/validation.tsv: val_evmt_miles
      title: Empty vehicle miles on the validation episodes
      y_label: EVMT per episode (mi)
  - training reward:
      template: seeds
      x: iteration
      y:
        reports/curves/training_episode_reward.tsv: episode_reward
      title: Reward per training episode
      y_label: reward
  - training wait:
      template: seeds_log
      x: iteration
      y:
        reports/curves/training_avg_wait_min.tsv: avg_wait_min
      title: Average wait in the training episodes (the sampling policy)
      y_label: average wait (min)
  - policy loss:
      template: seeds
      x: iteration
      y:
        reports/curves/training_policy_loss.tsv: policy_loss
      y_label: clipped surrogate loss
  - value loss:
      template: seeds
      x: iteration
      y:
        reports/curves/training_value_loss.tsv: value_loss
      y_label: value loss
  - approx KL:
      template: seeds
      x: iteration
      y:
        reports/curves/training_approx_kl.tsv: approx_kl
      title: Approximate KL divergence per update
      y_label: approx KL
