#!/usr/bin/env bash
# Runs the shipped experiments that have data here and writes RESULTS.md with their tables and
# figures: the built-in comparison, the asynchronous ablation, the scalability study (built-in
# data widened to M modalities), and the CPU-sized Table I / III on the MuJoCo stand-ins
# (generated into data/ first). Finished cells are kept, so a re-run only redoes what is missing.
#   bash experiments/make_results.sh [SEEDS] [MUJOCO_SEEDS]
# UNIOMA_BIN=PATH uses that binary instead of building target/release/unioma.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
seeds="${1:-5}"
mseeds="${2:-3}"
bin="${UNIOMA_BIN:-}"
if [ -z "$bin" ]; then
  cargo build --release -q -p unioma-cli
  bin=./target/release/unioma
fi
start=$(date +%s)
for set in push vfd vip vat; do
  [ -f "data/$set/manifest.json" ] || $bin data generate "$set" --samples 2000 --seed 0 --out "data/$set"
done
{
  echo "# Results"
  echo
  echo "Produced by \`bash experiments/make_results.sh $seeds $mseeds\` ($(date -u +%Y-%m-%d), $(nproc) cores, burn flex"
  echo "CPU backend): each experiment below with \`unioma experiment FILE --seeds S\` and \`unioma report\`."
  echo "Data: the built-in pushing set (Rust) and the MuJoCo stand-ins push, vfd, vip and vat (2000"
  echo "samples each, vat = 500 objects; \`unioma data generate\`); the scalability study uses the built-in"
  echo "data widened to M modalities. Schedules are"
  echo "short (3-5 epochs) to fit two cores. Absolute numbers are not comparable to the paper's;"
  echo "compare orderings and ratios."
  cat experiments/results_reading.md
} > RESULTS.md.tmp
run() {
  local exp=$1 s=$2
  local name
  name=$(grep -m1 '^name' "experiments/$exp.toml" | sed 's/.*"\(.*\)"/\1/')
  local t0
  t0=$(date +%s)
  $bin experiment "experiments/$exp.toml" --seeds "$s" --out "experiments/out/$name"
  $bin report "experiments/out/$name" --out "docs/results/$name" --title "$name"
  echo >> RESULTS.md.tmp
  echo "*$name: $(( $(date +%s) - t0 )) s in this invocation (finished cells are skipped, so a re-run reports only what it redid).*" >> RESULTS.md.tmp
  sed -e "s#](\([A-Za-z0-9_.-]*\.png\))#](docs/results/$name/\1)#g" -e 's/^# /## Experiment: /' -e 's/^## \([^E]\)/### \1/' \
    "docs/results/$name/results.md" >> RESULTS.md.tmp
}
run builtin "$seeds"
run ablation_async "$seeds"
run table2_scalability "$seeds"
run table1_cpu "$mseeds"
run table3_cpu "$mseeds"
echo >> RESULTS.md.tmp
echo "Total time of this run: $(( $(date +%s) - start )) s." >> RESULTS.md.tmp
mv RESULTS.md.tmp RESULTS.md
echo "RESULTS.md written"
