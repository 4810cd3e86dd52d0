# Parameters of the pipeline. Each stage reads its own section plus the shared
# top-level keys; `python -m config` validates this file. It is kept in the layout that
# `dvc exp run -S key=value` writes (lists one item per line, an empty value is null),
# so that such a run changes the one line of its key.
seed: 0            # master seed: sample city, tie-breaking jitter, PPO
alpha: 10.0        # weight of EVMT against passenger queue in the PPO reward
borough: Manhattan # borough whose zones form the network

data:
  source: sample   # sample (offline sample city) | tlc (download) | local (files below)
  service: yellow  # yellow (the paper's taxis) | fhvhv (High Volume FHV: Uber, Lyft, Via, Juno; from 2019-02)
  year: 2019       # the one month's year (2009 to 2100) when months is null
  month: 12        # and its month, 1 to 12
  months:          # several months instead of year/month: ["2019-10", "2019-11", "2019-12"] or "2019-10..2019-12"
  sample_rows: 6896317   # rows of each sample city month (the paper's December 2019 has 6,896,317)
  sample_rows_fhvhv: 20000000  # the same with data.service fhvhv (a High Volume FHV month: about 20 million)
  urls:            # http(s) URLs of source tlc; the trips templates (yellow: trips, fhvhv: fhvhv_trips) may use {year} and {month}
    trips: 
      https://d37ci6vzurychx.cloudfront.net/trip-data/yellow_tripdata_{year:04d}-{month:02d}.parquet
    fhvhv_trips: 
      https://d37ci6vzurychx.cloudfront.net/trip-data/fhvhv_tripdata_{year:04d}-{month:02d}.parquet
    zones: https://d37ci6vzurychx.cloudfront.net/misc/taxi_zones.zip
    lookup: https://d37ci6vzurychx.cloudfront.net/misc/taxi_zone_lookup.csv
  http:
    connect_timeout_s: 10.0   # seconds to connect, > 0
    read_timeout_s: 60.0      # seconds without a byte before an attempt fails, > 0
    retries: 4                # further attempts after a failed one, 0 to 20 (each resumes the partial file)
    backoff_s: 2.0            # wait before retry k: backoff_s * 2**k seconds, >= 0
  local:
    trips:         # a TLC trips parquet of data.service (with data.months: a list, one per month, in order)
    zones:         # a taxi-zone shapefile (.shp) or its zip
    lookup:        # the taxi-zone lookup CSV

clean:
  trip_time_s:                     # [min, max] seconds of dropoff - pickup, inclusive
  - 60
  - 7200
  distance_mi:                     # [min, max] trip distance in miles, inclusive
  - 0.1
  - 20.0
  ratecodes:                       # RatecodeIDs kept (TLC: 1 standard, 2 JFK, 3 Newark, ...)
  - 1
  passengers:                      # [min, max] passenger count, inclusive
  - 1
  - 6
  mta_tax:                         # the values admitted, in dollars
  - 0.5
  improvement_surcharge:           # the values admitted, in dollars
  - 0.3
  congestion_surcharge:            # the values admitted, in dollars; [0.0, 2.5] also admits trips without it
  - 2.5
  holiday_cutoff: '2019-12-22'     # keep pickups strictly before this date (both services)
  weekdays:                        # Monday = 0 (both services)
  - 0
  - 1
  - 2
  - 3
  - 4
  fhvhv:                           # data.service fhvhv: these rules instead of the yellow ones above
    trip_time_s:                   # [min, max] seconds of trip_time (the 2019 layout: dropoff - pickup), inclusive
    - 60
    - 7200
    trip_miles:                    # [min, max] trip_miles, inclusive; the 2019 seven-column layout has none: not applied
    - 0.1
    - 20.0
    companies:                     # hvfhs_license_num kept: HV0002 Juno, HV0003 Uber, HV0004 Via, HV0005 Lyft
    - HV0002
    - HV0003
    - HV0004
    - HV0005
    exclude_shared_matched: false  # drop matched shared rides (shared_match_flag Y; the 2019 layout: SR_Flag 1)
    exclude_access_a_ride: false   # drop access-a-ride trips (access_a_ride_flag Y; the 2019 layout has no flag)
demand:
  # time-of-day bins [start, end), contiguous; the rates are constant within a bin. Default: the paper's
  # one 8-9 AM bin. Hourly from 06:00 to 22:00: "06:00..22:00/60m" (start..end/step in minutes).
  # clean keeps the pickups of their span (the first start to the last end).
  bins:
  - - 08:00
    - 09:00
  arrival_time: pickup             # a passenger's arrival: pickup | request (data.service fhvhv, 24-column layout)
zones:
  metric_crs: EPSG:2263            # planar CRS in which centroids are computed

fit:
  top_zones: 20                    # the busiest zones the model keeps (2 to 263), or all: the whole connected network
  min_arrivals: 50                 # fewer interarrivals than this: flagged, not tested (held out: fewer fit-day pickups)
  jitter_ties: true                # spread same-second pickups uniformly within their second
  holdout_fit_days: 10             # held-out validation: the first this many weekdays fitted, the rest predicted

model:
  speed_mph: 10.0                  # vehicle speed, > 0: t_ij = d_ij / speed (the paper's 10 mph)
  distance: paper                  # paper (the paper's lat/lon-swapped haversine, its Table 4) | haversine (great-circle)
  travel_time: speed               # speed (distance / speed_mph) | observed (mean trip time)

report:
  qq_zones:                        # the paper's high / medium / low demand examples
  - 236
  - 231
  - 211
sim:
  horizon_s: 36000                 # T: a 10-hour episode in 1-second steps
  rebalance_interval: 100          # Delta: seconds between rebalancing decisions (360 per episode)
  neighbors: min(30, n-1)          # k of Neighbor(i), nearest by travel time: the authors' 30, capped at n - 1; all = n - 1 (see sim/policies)
  dispatch_ratio: {'1000': 0.5, '600': 1.0, default: 0.5}  # dpr: share of a node's idle vehicles one RL action sends; per fleet (keys quoted; default: the others), or one number
  obs_due_intervals: 3             # K: observation shows vehicles due in each of the next K intervals
  backpressure_scale_miles: 0.25   # beta (miles) of BackPressure's score f (sim/policies/backpressure.py)
  backpressure_pull: all_before    # waiting (nodes with waiting passengers) | all | all_before (every node)
  backpressure_f: sqrt             # log: beta * ln(1 + v) | linear: beta * v | sqrt: beta * sqrt(v)
  costsensitive_time_limit_s: 2.0  # HiGHS time limit per CostSensitive decision
  costsensitive_lookahead_intervals: 1  # H: CostSensitive's v_i = idle + vehicles due within H intervals
  costsensitive_pairs: all         # all (the paper's complete graph) | surplus_to_short (sparser: for large networks)
  invalid_action: raise            # raise | clip: a decision with sum_j y_ij > v_i is a policy bug
  patience_s:                      # mean (s) of an exponential patience: unserved riders leave when it runs out; null: never (the paper)

reward:                            # units of the PPO reward -sum p - alpha * EVMT (see sim/objective.py)
  evmt_unit: max_row_sum           # max_row_sum (the authors': EVMT / largest row sum of d) | miles (the paper's)
  queue_weights: arrival_share     # arrival_share (the authors' environment) | none (sum_i p_i)
  abandon_weight: 0.0              # w: the reward loses w per rider who leaves unserved (with sim.patience_s)

eval:
  episodes: 10                     # test episodes per policy and fleet (seeds eval.seed, episode 0..N-1)
  seed: 0                          # seed of the test episodes
  fleets:                          # vehicles, or "<f>x": f times the fluid bound, rounded up (sim/fleets.py)
  - 1000
  - 600
  policies:                        # names in sim/policies' registry
  - PPO
  - MaxWeight
  - BackPressure
  - Proportional
  - CostSensitive
  - FluidLP
  - None
  arrivals: poisson                # poisson (drawn from the model) | replay (the held-out weekdays' recorded trips, sim/replay.py)
  replay_trip_time: model          # with replay: model (passengers ride t_ij = d_ij / speed) | recorded (their recorded trip times)

ppo:                               # PPO (sim/ppo); `python -m config --resolved` prints every training job's settings
  profile:                         # null: the values below | paper | smoke: the set of ppo.profiles that replaces the keys it lists
  iterations: 800                  # per train-stage policy: one number, or one per number of vehicles ({"600": 400, default: 800})
  episodes_per_iteration: 8        # whole episodes of sim.horizon_s per iteration
  epochs: 2                        # passes over each iteration's transitions
  minibatch: 256                   # transitions per gradient step
  lr: 0.001                        # Adam's learning rate, > 0
  anneal_lr: false                 # linear learning-rate decay to 0
  gamma: 0.99                      # the paper's discount (Section 5.3)
  gae_lambda: 0.95                 # lambda of generalised advantage estimation, 0 to 1
  clip_coef: 0.2                   # PPO's clip of the probability ratio, 1 +- clip_coef
  clip_value: true                 # clip the value loss the same way
  ent_coef: 0.0                    # the paper names no entropy bonus
  vf_coef: 0.5                     # weight of the value loss, >= 0
  max_grad_norm: 0.5               # global gradient-norm clip, > 0
  architecture: shared             # shared (one network for every zone) | mlp (the paper's perceptrons of the whole observation)
  hidden: 256                      # units per hidden layer: the paper's 2 x 256 tanh
  layers: 2                        # hidden layers of each network, 1 to 8
  zone_hidden: 32                  # shared: units of each zone's encoder
  zone_embed: 16                   # shared: size of a zone's query and key
  norm_obs: true                   # observations by their running mean and variance
  norm_reward: true                # rewards by the running deviation of the discounted return
  reward_memory: 10                # iterations of returns that deviation remembers: N (older ones fade) | null, the whole run
  checkpoint_every: 10             # iterations between checkpoints and validations against MaxWeight
  validation_episodes: 4           # episodes per validation, 1 to 1000
  validation_seed: 10000           # validation passengers: seeds far from the test episodes' 0..N-1
  seeds: 3                         # training seeds per fleet (seed, seed + 1, ...)
  device: auto                     # gradient steps on cuda when PyTorch sees a GPU, else cpu
  sweep:                           # the paper's trade-off: one PPO policy per alpha at one fleet size
    alphas:                        # distinct, >= 0 (the paper's Table 1's)
    - 0.01
    - 0.1
    - 1
    - 10
    - 100
    - 1000
    fleet:                         # null: the first of eval.fleets (vehicles, or e.g. "1.25x")
    warm_start: below              # below (alphas under alpha fine-tune the train stage's policy; alpha is it) | all | none (all from scratch, the paper's way)
    iterations: 250                # of a policy from scratch
    warm_iterations: 100           # of a fine-tuning
    seeds: 1                       # training seeds per alpha
  profiles:
    paper:                         # the paper's Table 3: 2,000 iterations of about 4,000 decisions (11 episodes), 30 epochs
      iterations: 2000
      episodes_per_iteration: 11
      epochs: 30
      minibatch: 128
      lr: 0.0003
      checkpoint_every: 20
      sweep: {iterations: 2000, warm_iterations: 500}
    smoke:                         # a tiny run: checks that everything runs, learns nothing
      iterations: 2
      episodes_per_iteration: 2
      epochs: 1
      minibatch: 128
      hidden: 32
      checkpoint_every: 1
      validation_episodes: 1
      sweep: {iterations: 2, warm_iterations: 1}

ray:                               # fan-out of training runs and evaluations as Ray tasks (sim/fanout.py)
  workers: 2                       # tasks at a time on the local Ray, one core each (1: no Ray, everything in the stage's process)
  address:                         # an existing Ray cluster ("auto", "host:6379", "ray://host:10001" with ray[client]); null: $RAY_ADDRESS if set, else a local Ray
