#!/usr/bin/env bash
# One device call: install the carried wheels, then run the given benchmark or comparison step,
# copying its JSON / reports to $OUT as soon as each finishes. Usage: bash docs/gpu_run.sh STEP
set -uo pipefail
# WHL: the carried wheels (default .whl; a snapshot of the tree under .gpu/ passes ../../.whl)
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$HOME/site" "${WHL:-.whl}"/*.whl \
  && export PYTHONPATH=$PWD:$HOME/site || exit 1
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$OUT/gpu.txt" 2>&1
case "$1" in
  bench)
    python -m bench env --batch 4096 --robots 30 --contacts none --filter off on --steps 100 \
      --out "$OUT/bench_env.json" 2>&1 | tee "$OUT/bench_env.log"
    python -m bench train --batch 4096 --robots 30 --steps 100 --agents community baseline dqn --variants train 'no update' \
      --out "$OUT/bench_train.json" 2>&1 | tee "$OUT/bench_train.log"
    ;;
  scale)
    python -m bench env --batch 1024 --robots 30 100 200 500 --contacts none --filter off on --steps 50 \
      --neighbors all_pairs grid --consume all --no-raw --no-jaxmarl --out "$OUT/bench_env_n.json" 2>&1 \
      | tee "$OUT/bench_env_n.log"
    ;;
  solution)
    shift
    python -m bench solution "$@" --out "$OUT/bench_solution.json" 2>&1 | tee "$OUT/bench_solution.log"
    ;;
  compare)
    # bash docs/gpu_run.sh compare SETTING ARM [ARM...]: each arm's 10 seeds in one program, one
    # report per arm (merged later with eval.compare --merge), copied out after every arm.
    shift; setting=$1; shift
    for arm in "$@"; do
      python -m eval.compare --num-worlds 1024 --steps 10000 --episodes 64 --runs-dir runs/gpu --settings "$setting" \
        --arms "$arm" --out "runs/gpu/report-$setting-$arm" 2>&1 | tee "$OUT/compare-$arm.log"
      tag=$(ls runs/gpu | grep -E '^n[0-9]+-k' | head -1)
      tar czf "$OUT/report-$arm.tgz" "runs/gpu/report-$setting-$arm" \
        $(ls -d runs/gpu/*/"$arm"/eval/metrics.json runs/gpu/*/"$arm"/curve.jsonl runs/gpu/*/"$arm"/run.yaml 2>/dev/null)
    done
    ;;
esac
