# Sourced by the worlds scripts: makes datasets/generated/eval-1000-<world> (gen-soles --n
# 1000 --seed 100 in each of the three worlds) where it is missing. Needs $tc, the toolchain.
worlds_data() {
  local world data
  for world in default random heldout; do
    data=datasets/generated/eval-1000-$world
    [ -f "$data/annotations/test.json" ] ||
      $tc gen-soles --quiet --n 1000 --seed 100 --world "recipes/world-$world.toml" --out "$data"
  done
}
