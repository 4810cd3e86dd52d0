# Parameters of the pipeline. Each stage reads its own section plus the shared
# top-level keys; `python -m config` validates this file.
seed: 0            # master seed: sample city, tie-breaking jitter, PPO
alpha: 10.0        # weight of EVMT against passenger queue in the PPO reward
borough: Manhattan # borough whose zones form the network

data:
  source: sample   # sample (offline sample city) | tlc (download) | local (files below)
  year: 2019
  month: 12
  months: null     # several months instead of year/month: ["2019-10", "2019-11", "2019-12"] or "2019-10..2019-12"
  sample_rows: 6896317   # rows of each sample city month (the paper's December 2019 has 6,896,317)
  urls:
    trips: "https://d37ci6vzurychx.cloudfront.net/trip-data/yellow_tripdata_{year:04d}-{month:02d}.parquet"
    zones: "https://d37ci6vzurychx.cloudfront.net/misc/taxi_zones.zip"
    lookup: "https://d37ci6vzurychx.cloudfront.net/misc/taxi_zone_lookup.csv"
  http:
    connect_timeout_s: 10.0
    read_timeout_s: 60.0
    retries: 4
    backoff_s: 2.0
  local:
    trips: null    # a TLC yellow trips parquet (with data.months: a list, one per month, in order)
    zones: null    # a taxi-zone shapefile (.shp) or its zip
    lookup: null   # the taxi-zone lookup CSV

clean:
  trip_time_s: [60, 7200]          # inclusive
  distance_mi: [0.1, 20.0]         # inclusive
  ratecodes: [1]
  passengers: [1, 6]               # inclusive
  mta_tax: [0.5]
  improvement_surcharge: [0.3]
  congestion_surcharge: [2.5]      # [0.0, 2.5] also admits trips without the surcharge
  holiday_cutoff: "2019-12-22"     # keep pickups strictly before this date
  weekdays: [0, 1, 2, 3, 4]        # Monday = 0

demand:
  # time-of-day bins [start, end), contiguous; the rates are constant within a bin. Default: the paper's
  # one 8-9 AM bin. Hourly from 06:00 to 22:00: "06:00..22:00/60m" (start..end/step in minutes).
  # clean keeps the pickups of their span (the first start to the last end).
  bins: [["08:00", "09:00"]]

zones:
  metric_crs: "EPSG:2263"          # planar CRS in which centroids are computed

fit:
  top_zones: 20
  min_arrivals: 50                 # fewer interarrivals than this: flagged, not tested (held out: fewer fit-day pickups)
  jitter_ties: true                # spread same-second pickups uniformly within their second
  holdout_fit_days: 10             # held-out validation: the first 10 weekdays (two weeks) fitted, the rest predicted

model:
  speed_mph: 10.0
  distance: paper                  # paper (the paper's lat/lon-swapped haversine, its Table 4) | haversine (great-circle)
  travel_time: speed               # speed (distance / speed_mph) | observed (mean trip time)

report:
  qq_zones: [236, 231, 211]        # the paper's high / medium / low demand examples

sim:
  horizon_s: 36000                 # T: a 10-hour episode in 1-second steps
  rebalance_interval: 100          # Delta: seconds between rebalancing decisions (360 per episode)
  neighbors: min(30, n-1)          # k of Neighbor(i), nearest by travel time: the authors' 30, capped at n - 1; all = n - 1 (see sim/policies)
  dispatch_ratio: {"1000": 0.5, "600": 1.0, default: 0.5}  # dpr: share of a node's idle vehicles one RL action sends; per fleet (keys quoted; default: the others), or one number
  obs_due_intervals: 3             # K: observation shows vehicles due in each of the next K intervals
  backpressure_scale_miles: 0.25   # beta (miles) of BackPressure's score f (sim/policies/backpressure.py)
  backpressure_pull: all_before    # waiting (nodes with waiting passengers) | all | all_before (every node)
  backpressure_f: sqrt             # log: beta * ln(1 + v) | linear: beta * v | sqrt: beta * sqrt(v)
  costsensitive_time_limit_s: 2.0  # HiGHS time limit per CostSensitive decision
  costsensitive_lookahead_intervals: 1  # H: CostSensitive's v_i = idle + vehicles due within H intervals
  costsensitive_pairs: all         # all (the paper's complete graph) | surplus_to_short (sparser: for large networks)
  invalid_action: raise            # raise | clip: a decision with sum_j y_ij > v_i is a policy bug
  patience_s: null                 # mean (s) of an exponential patience: unserved riders leave when it runs out; null: never (the paper)

reward:                            # units of the PPO reward -sum p - alpha * EVMT (see sim/objective.py)
  evmt_unit: max_row_sum           # max_row_sum (the authors' environment, 39.57 mi here) | miles (the paper's equation)
  queue_weights: arrival_share     # arrival_share (the authors' environment) | none (sum_i p_i)
  abandon_weight: 0.0              # w: the reward loses w per rider who leaves unserved (with sim.patience_s)

eval:
  episodes: 10                     # test episodes per policy and fleet (seeds eval.seed, episode 0..N-1)
  seed: 0
  fleets: [1000, 600]              # vehicles, or "<f>x": f times the fluid bound, rounded up (sim/fleets.py)
  policies: [PPO, MaxWeight, BackPressure, Proportional, CostSensitive, None]
  arrivals: poisson                # poisson (drawn from the model) | replay (the held-out weekdays' recorded trips, sim/replay.py)
  replay_trip_time: model          # with replay: model (passengers ride t_ij = d_ij / speed) | recorded (their recorded trip times)

ppo:
  profile: default                 # default (800 iterations, fleets 1000 / 600: 700 / 300; the sweep 400, "1.25x" 150) | paper (the paper's Table 3) | smoke (tests)
  iterations: null                 # null keeps the profile's; one number (e.g. -S ppo.iterations=800), or one per fleet as eval.fleets writes it ({"600": 400}, keys quoted; unlisted: the profile's)
  episodes_per_iteration: null     # each iteration runs this many whole 10-hour episodes (360 decisions each)
  epochs: null
  minibatch: null
  lr: null
  checkpoint_every: null           # iterations between checkpoints (and validation against MaxWeight)
  validation_episodes: null
  seeds: 2                         # training seeds per fleet (seed, seed + 1, ...); results are given per seed and across them (3: an estimated 6 min more)
  device: auto                     # gradient steps on cuda when PyTorch sees a GPU, else cpu (the CPU build here: cpu)
  sweep:                           # the paper's trade-off: one PPO policy per alpha at one fleet size
    alphas: [0.01, 0.1, 1, 10, 100, 1000]
    fleet: null                    # null: the first of eval.fleets (vehicles, or e.g. "1.25x")
    iterations: null               # from scratch (one number, or per fleet as ppo.iterations); null: the profile's sweep budget (default: 400, "1.25x" 150; paper and smoke: their own)
    warm_start: below              # below (alphas under the top-level alpha fine-tune the train stage's policy; that alpha is it) | all | none (all from scratch, the paper's way)
    warm_iterations: null          # per fine-tuning, as iterations; null: the profile's (default: 100, "1.25x" 50; others a quarter of their iterations)
    seeds: 1                       # training seeds per alpha (one: each more seed adds the sweep's minutes again, beyond the 30-minute budget)

ray:                               # fan-out of training runs and evaluations as Ray tasks (sim/fanout.py)
  workers: 2                       # tasks at a time on the local Ray, one core each (1: no Ray, everything in the stage's process)
  address: null                    # an existing Ray cluster ("auto", "ray://host:10001"); null: $RAY_ADDRESS if set, else a local Ray
