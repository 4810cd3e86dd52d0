#!/usr/bin/env bash
# The train stage end to end, this commit against 3852c89 (the learner before the compiled rollout):
# `dvc repro -s train` at fleet 1,000, one seed, one worker, ITERATIONS iterations, in two scratch clones
# of this repository that share this checkout's .venv and a copy of its demand model. Each clone first
# runs 10 iterations (numba's cache then holds the compiled code), then the timed run with ITERATIONS
# (a checkpoint of other settings is not resumed, so the timed run trains all of them from the start,
# validation and start-up included). Prints the wall time of each and their ratio; a benchmark, not a test.
#
#   bash benchmarks/bench_train_stage.sh [MODEL_DIR=data/model] [ITERATIONS=110]
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
model=$(cd "${1:-$repo/data/model}" && pwd)
iterations=${2:-110}
py="$repo/.venv/bin/python"
setp() {  # setp N: the scratch clone's params for this measurement
  "$py" - "$1" <<'PY'
import sys, yaml
p = yaml.safe_load(open("params.yaml"))
p["ppo"]["iterations"] = int(sys.argv[1]); p["ppo"]["seeds"] = 1
p["ray"]["workers"] = 1; p["eval"]["fleets"] = [1000]
yaml.safe_dump(p, open("params.yaml", "w"), sort_keys=False)
PY
}
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
declare -A took
for rev in 3852c89 HEAD; do
  dir="$scratch/$rev"
  git clone -q "$repo" "$dir"
  (cd "$dir" && git checkout -q "$(cd "$repo" && git rev-parse "$rev")")
  ln -s "$repo/.venv" "$dir/.venv"
  mkdir -p "$dir/data" && cp -r "$model" "$dir/data/model"
  cd "$dir"
  export PATH="$dir/.venv/bin:$PATH"
  setp 10; dvc repro -s train > warm-up.log 2>&1
  setp "$iterations"
  s=$(date +%s.%N); dvc repro -s train > timed.log 2>&1; e=$(date +%s.%N)
  took[$rev]=$("$py" -c "print(round($e - $s, 1))")
  echo "$rev ($(git log --oneline -1 | cut -c1-7)): $iterations iterations of the train stage in ${took[$rev]} s"
  cd "$repo"
done
"$py" -c "print(f'ratio {${took[3852c89]} / ${took[HEAD]}:.2f} (3852c89 time / this commit time)')"
