# Sourced by the scripts after `cd` to the repository root: builds the toolchain, sets
# $tc to it and $tmp to a temporary folder removed on exit, and defines eval_data and
# worlds_data (the seed-100 evaluation sets, made where they are missing).
cargo build --release --locked -q -p toolchain
tc=target/release/toolchain
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

# eval_data [DIR]: sets $data to DIR (default datasets/generated/eval-1000) and makes
# gen-soles --n 1000 --seed 100 (the default world) there where it is missing.
eval_data() {
  data=${1:-datasets/generated/eval-1000}
  [ -f "$data/annotations/test.json" ] || $tc gen-soles --quiet --n 1000 --seed 100 --out "$data"
}

# worlds_data: datasets/generated/eval-1000-<world>, gen-soles --n 1000 --seed 100 in each
# of the three worlds.
worlds_data() {
  local world data
  for world in default random heldout; do
    data=datasets/generated/eval-1000-$world
    [ -f "$data/annotations/test.json" ] ||
      $tc gen-soles --quiet --n 1000 --seed 100 --world "recipes/world-$world.toml" --out "$data"
  done
}
