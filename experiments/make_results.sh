#!/usr/bin/env bash
# Runs the shipped experiments that have data here (built-in comparison, asynchronous
# ablation, scalability) and writes RESULTS.md with their tables and figures.
#   bash experiments/make_results.sh [SEEDS]
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
seeds="${1:-5}"
cargo build --release -q -p unioma-cli
bin=./target/release/unioma
start=$(date +%s)
{
  echo "# Results"
  echo
  echo "Produced by \`bash experiments/make_results.sh $seeds\` ($(date -u +%Y-%m-%d), $(nproc) cores, burn flex CPU backend):"
  echo "each experiment below with \`unioma experiment FILE --seeds $seeds\` and \`unioma report\`."
  echo "Only the built-in pushing data exists on this machine (the MuJoCo stand-ins of issue 3 are"
  echo "not generated yet), so Table I / III files are shipped but not run; the scalability study uses"
  echo "the built-in data widened to M modalities. Absolute numbers are not comparable to the paper's;"
  echo "orderings and ratios are."
} > RESULTS.md.tmp
for exp in builtin ablation_async table2_scalability; do
  name=$(grep '^name' "experiments/$exp.toml" | sed 's/.*"\(.*\)"/\1/')
  t0=$(date +%s)
  $bin experiment "experiments/$exp.toml" --seeds "$seeds" --out "experiments/out/$name"
  $bin report "experiments/out/$name" --out "docs/results/$name" --title "$name"
  echo >> RESULTS.md.tmp
  echo "<!-- $name: $(( $(date +%s) - t0 )) s -->" >> RESULTS.md.tmp
  sed -e "s#](\([a-z0-9_.-]*\.png\))#](docs/results/$name/\1)#g" -e 's/^# /## Experiment: /' -e 's/^## \([^E]\)/### \1/' \
    "docs/results/$name/results.md" >> RESULTS.md.tmp
done
echo >> RESULTS.md.tmp
echo "Total time: $(( $(date +%s) - start )) s." >> RESULTS.md.tmp
mv RESULTS.md.tmp RESULTS.md
echo "RESULTS.md written"
