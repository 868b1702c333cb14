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
  crossover)
    # where scenario.neighbors auto should switch on this device: equal robots in total
    python -m bench env --robots 30 150 300 500 --robots-total 30000 --contacts none --filter on --steps 50 \
      --neighbors all_pairs grid --consume all --no-raw --no-jaxmarl --out "$OUT/bench_env_crossover.json" 2>&1 \
      | tee "$OUT/bench_env_crossover.log"
    ;;
  solution)
    shift
    python -m bench solution "$@" --out "$OUT/bench_solution.json" 2>&1 | tee "$OUT/bench_solution.log"
    ;;
  compare)
    # bash docs/gpu_run.sh compare SETTING ARM [ARM...]: each arm's 10 seeds in one program, one
    # report per arm (merged later with eval.compare --merge). An ARM may be NAME:field=value,...
    # (an arm of its own); STEPS (default 10000) sets the budget. After every arm, everything so
    # far (reports, logs, the arms' metrics, curves and configs) is copied out as one archive,
    # $OUT/results-SETTING.tgz, with the wall time of each arm in runs/gpu/logs/walls.txt.
    shift; setting=$1; shift
    mkdir -p runs/gpu/logs
    for spec in "$@"; do
      arm=${spec%%:*}
      if [ "$arm" = "$spec" ]; then how=(--arms "$arm"); else how=(--arms "$arm" --arm "$spec"); fi
      t0=$(date +%s)
      python -m eval.compare --num-worlds 1024 --steps "${STEPS:-10000}" --episodes 64 --runs-dir runs/gpu \
        --settings "$setting" "${how[@]}" --out "runs/gpu/report-$setting-$arm" > "runs/gpu/logs/compare-$setting-$arm.log" 2>&1
      echo "$setting $arm rc=$? wall_s=$(( $(date +%s) - t0 ))" | tee -a runs/gpu/logs/walls.txt
      tail -3 "runs/gpu/logs/compare-$setting-$arm.log"
      tar czf "$OUT/results-$setting.tgz" runs/gpu/logs $(ls -d runs/gpu/report-* runs/gpu/*/*/eval/metrics.json \
        runs/gpu/*/*/curve.jsonl runs/gpu/*/*/run.yaml runs/gpu/*/*/summary.json 2>/dev/null)
    done
    ;;
esac
