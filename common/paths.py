"""Where each stage reads and writes, relative to the repository root.

``dvc.yaml`` lists the same paths; keeping them here means code and tests agree.
"""

from pathlib import Path

#: The paper's published tables as CSV (data only, read by any stage that compares with the paper).
PAPER_DIR = Path(__file__).resolve().parents[1] / "paper"

RAW_DIR = Path("data/raw")
RAW_TRIPS = RAW_DIR / "trips.parquet"          # TLC yellow trips, one month
RAW_ZONES = RAW_DIR / "taxi_zones.zip"         # TLC taxi-zone shapefile, zipped
RAW_LOOKUP = RAW_DIR / "taxi_zone_lookup.csv"  # LocationID -> Borough, Zone, service_zone
RAW_MANIFEST = RAW_DIR / "manifest.json"       # source, month, checksums of the three files
CACHE_DIR = Path("data/cache")                 # partial downloads, outside the atomic data/raw on purpose

CLEAN_TRIPS = Path("data/clean/trips.parquet")  # the modelling set: clean weekday trips in the bins' span
FUNNEL = Path("results/clean/funnel.json")      # rows left after each cleaning step
DAILY_COUNTS = Path("results/clean/daily_counts.csv")  # clean window trips per date (all days)

ZONES_TABLE = Path("data/zones/zones.csv")      # borough zones: centroid, component flag
ZONES_SUMMARY = Path("results/zones/summary.json")
ZONES_SHAPES = Path("results/zones/shapes.geojson")  # simplified outlines, drawn by the fits report

FIT_DIR = Path("results/fit")
FIT_ZONES = FIT_DIR / "zones.csv"               # per-zone rate, tests, dispersion, flags
FIT_DAILY = FIT_DIR / "daily_means.csv"         # per zone and weekday: arrivals, mean interarrival
FIT_QQ = FIT_DIR / "qq.csv"                     # per zone: empirical vs exponential quantiles
FIT_SELECTED = FIT_DIR / "selected_zones.json"  # the top zones by demand, in demand order
FIT_HOLDOUT = FIT_DIR / "holdout.json"  # the model's prediction of held-out days (pipeline/holdout.py)
FIT_BINS = FIT_DIR / "bins.csv"                 # per zone and time bin: the fits and the constant-rate tests

MODEL_DIR = Path("data/model")                  # the calibrated demand model (format: common.contracts.demand_model)
MODEL_ALT_DIR = Path("data/model_alt")          # the same demand on the other model.distance reading
MODELS_DIR = Path("models")                     # learned policies (PPO: models/ppo/fleet_<m>/)

FITS_REPORT = Path("reports/fits.html")


#: The columns of CLEAN_TRIPS (written by pipeline.clean), and those of CLEAN_TRIPS and ZONES_TABLE
#: (pipeline.zones) that the fit and demand stages read.
CLEAN_COLUMNS = ("pickup", "dropoff", "PULocationID", "DOLocationID", "trip_time_s", "trip_distance", "date",
                 "day_of_week")
FIT_TRIP_COLUMNS, FIT_ZONE_COLUMNS = ("pickup", "PULocationID", "date"), ("LocationID", "in_network")
DEMAND_TRIP_COLUMNS = ("pickup", "PULocationID", "DOLocationID", "trip_time_s", "date")
DEMAND_ZONE_COLUMNS = ("LocationID", "lat", "lon")
