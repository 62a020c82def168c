#!/usr/bin/env bash
# Runs the shipped experiments that RESULTS.md reports and writes RESULTS.md with their tables
# and figures, all at the trainer's defaults (docs/config.md) and each file's own schedule: the
# built-in comparison, the structural-gap set at the defaults, with alpha swept and with the
# stage-1 barycenter solved or at the held pairing, all selected on validation, the
# asynchronous ablation and the scalability study (M = 4..7 on the
# widened built-in data), and the CPU-sized Tables I and III on the MuJoCo stand-ins (push, vfd,
# vfp, vat; vip), generated here when missing. Finished cells are kept, so a re-run only redoes
# what is missing.
#   bash experiments/make_results.sh [SEEDS] [ASYNC_SEEDS] [SCALING_SEEDS] [MUJOCO_SEEDS]
# UNIOMA_BIN=PATH uses that binary instead of building target/release/unioma; UNIOMA_JOBS=J
# runs J cells at a time (default 1); UNIOMA_SET="k=v k=v" adds --set overrides to every cell
# (e.g. "optim.threads=1"; they do not change results, only how the work is spread).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
seeds="${1:-10}"
aseeds="${2:-$seeds}"
tseeds="${3:-3}"
mseeds="${4:-3}"
jobs="${UNIOMA_JOBS:-1}"
sets=()
for kv in ${UNIOMA_SET:-}; do sets+=(--set "$kv"); done
bin="${UNIOMA_BIN:-}"
if [ -z "$bin" ]; then
  cargo build --release -q -p unioma-cli
  bin=./target/release/unioma
fi
start=$(date +%s)
[ -f data/gap/manifest.json ] || $bin data generate gap --noise-modality --out data/gap
for set in push vfd vat vip; do
  [ -f "data/$set/manifest.json" ] || $bin data generate "$set" --samples 2000 --seed 0 --out "data/$set"
done
{
  echo "# Results"
  echo
  echo "Produced by \`bash experiments/make_results.sh $seeds $aseeds $tseeds $mseeds\` ($(date -u +%Y-%m-%d), $(nproc) cores, burn flex"
  echo "CPU backend): each experiment below with \`unioma experiment FILE --seeds S\` and \`unioma report\`,"
  echo "every training key at its default (docs/config.md: relative alpha 0.1, lambda by"
  echo "plain gradient steps with tau 0.05, couplings held at the pairing of samples) unless the"
  echo "experiment file sets it. Data: the built-in pushing set (Rust; 2000 samples, 1500 in the scalability study, as the files set) and"
  echo "the structural-gap set (\`unioma data generate gap --noise-modality\`, 2000 samples), the"
  echo "MuJoCo stand-ins push, vfd (vfd and vfp are two modality choices of it), vat and vip (2000 samples each, seed 0); the"
  echo "scalability study widens the built-in data to M modalities. Schedules are short (3-5 epochs)"
  echo "to fit two cores. Absolute numbers are not comparable to the paper's;"
  echo "compare orderings and ratios."
  cat experiments/results_reading.md
} > RESULTS.md.tmp
run() {
  local exp=$1 s=$2
  local name
  name=$(grep -m1 '^name' "experiments/$exp.toml" | sed 's/.*"\(.*\)"/\1/')
  local t0
  t0=$(date +%s)
  $bin experiment "experiments/$exp.toml" --seeds "$s" --jobs "$jobs" --out "experiments/out/$name" ${sets[@]+"${sets[@]}"}
  $bin report "experiments/out/$name" --out "docs/results/$name" --title "$name"
  echo >> RESULTS.md.tmp
  echo "*$name: $s seeds; $(( $(date +%s) - t0 )) s in this invocation (finished cells are skipped, so a re-run reports only what it redid).*" >> RESULTS.md.tmp
  sed -e "s#](\([A-Za-z0-9_.-]*\.png\))#](docs/results/$name/\1)#g" -e 's/^# /## Experiment: /' -e 's/^## \([^E]\)/### \1/' \
    "docs/results/$name/results.md" >> RESULTS.md.tmp
}
run builtin "$seeds"
run gap_defaults "$seeds"
run gap_alpha "$seeds"
run gap_barycenter "$seeds"
run ablation_async "$aseeds"
run table2_scalability "$tseeds"
run table1_cpu "$mseeds"
run table3_cpu "$mseeds"
echo >> RESULTS.md.tmp
echo "Total time of this run: $(( $(date +%s) - start )) s." >> RESULTS.md.tmp
mv RESULTS.md.tmp RESULTS.md
echo "RESULTS.md written"
