#!/usr/bin/env bash
# One GPU job: install the dependency wheels of .whl/ (once per machine), then run the given benchmark or
# comparison step, copying its results to $OUT as soon as each part finishes. Every name written
# under $OUT is fixed or passed through safe_name: the device returns no file whose name holds
# anything but letters, digits, '-', '_' and '.' (tests/test_gpu_run.py checks each step's names).
# Usage: bash docs/gpu_run.sh STEP [ARGS]; STEP is bench, scale, crossover, solution, worlds,
# compare, group, generalise, fused, distill, paper K or merge.
set -uo pipefail
# The step and its argument are checked before anything is installed or written.
case "${1:-}" in
  bench|scale|crossover|solution|worlds|compare|group|fused|distill|merge) ;;
  paper) [[ "${2:-}" =~ ^[1-9][0-9]*$ ]] || { echo "error: paper K: K must be a call number >= 1, got '${2:-}'" >&2; exit 2; } ;;
  generalise) [[ "${2:-}" =~ ^[0-9]+,[0-9]+,[0-9.]+$ && "${3:-}" =~ ^[A-Za-z0-9_-]+$ && "${4:-}" =~ ^([1-9][0-9]*|-)$ ]] \
    || { echo "error: generalise SETTING ARM STEPS: allowed SETTING robots,communities,lambda (e.g. 40,5,0.6), ARM an arm name, STEPS a whole number >= 1 or '-', got '${2:-}' '${3:-}' '${4:-}'" >&2; exit 2; } ;;
  *) echo "error: step '${1:-}' is invalid: allowed bench, scale, crossover, solution, worlds, compare, group, generalise, fused, distill, paper K, merge" >&2; exit 2 ;;
esac
# GROUP (optional): a name of this step's own for its runs, report and archive (runs/gpu/GROUP,
# results-...-GROUP.tgz), so steps of one call that differ in COMPARE_ARGS neither reuse each
# other's runs nor write over each other's archive
[[ -z "${GROUP:-}" || "${GROUP}" =~ ^[A-Za-z0-9_-]+$ ]] || { echo "error: GROUP='${GROUP}' is invalid: allowed letters, digits, '-' and '_'" >&2; exit 2; }
# WHL: the folder of dependency wheels (default .whl; a snapshot of the tree under .gpu/ passes
# ../../.whl), or of site.tar.xz, the same wheels unpacked and packed by docs/gpu_pack.sh (a third
# of the size, for a device that takes a limited tree). A machine that installed the same wheels
# before skips the install.
WHL=${WHL:-.whl}
if [ -f "$WHL/site.tar.xz" ]; then
  stamp=$(md5sum < "$WHL/site.tar.xz" | cut -d' ' -f1)
  if [ "$(cat "$HOME/site/.wheels" 2>/dev/null)" != "$stamp" ]; then
    mkdir -p "$HOME/site" && tar -C "$HOME/site" -xJf "$WHL/site.tar.xz" \
      && echo "$stamp" > "$HOME/site/.wheels" || exit 1
  fi
else
  stamp=$(ls "$WHL"/*.whl 2>/dev/null | xargs -n1 basename | sort | md5sum | cut -d' ' -f1)
  if [ "$(cat "$HOME/site/.wheels" 2>/dev/null)" != "$stamp" ]; then
    python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$HOME/site" "$WHL"/*.whl \
      && echo "$stamp" > "$HOME/site/.wheels" || exit 1
  fi
fi
export PYTHONPATH=$PWD:$HOME/site
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$OUT/gpu.txt" 2>&1
RUNS=runs/gpu${GROUP:+/$GROUP}
# The paper's experiment: every call of a session must see the same PAPER_DONE (folders of
# reports made before, e.g. docs/results/gpu-h200-n40-k5-lam0.6/arms), since the plan's calls
# are packed around what it holds.
PAPER_DONE=${PAPER_DONE:-}
plan_args=(--plan paper --runs-dir "$RUNS")
[ -n "$PAPER_DONE" ] && plan_args+=(--done $PAPER_DONE)
mkdir -p "$RUNS/logs" "$RUNS/reports"

# everything so far (reports, logs, the arms' metrics, curves and configs; no checkpoints) as one
# archive: the device returns few files, so one archive per call, rewritten after each part
archive() {
  tar czf "$OUT/results-$(safe_name "$1${GROUP:+-$GROUP}").tgz" "$RUNS/logs" "$RUNS/reports" $(ls -d "$RUNS"/report "$RUNS"/*/*/eval/metrics.json \
    "$RUNS"/*/*/eval_params.json "$RUNS"/*/*/curve.jsonl "$RUNS"/*/*/run.yaml "$RUNS"/*/*/summary.json 2>/dev/null)
}

# a name that comes back from the device: letters, digits, '-', '_' and '.' only (40,5,0.6 -> 40_5_0.6)
safe_name() { printf '%s' "$1" | tr -c 'A-Za-z0-9._-' '_'; }

# seconds since a `date +%s%N` stamp, to the millisecond
since() { local ms=$(( ($(date +%s%N) - $1) / 1000000 )); printf '%d.%03d' $((ms / 1000)) $((ms % 1000)); }

# one JSON line of wall time: wall CALL KIND SETTING ARM RC SECONDS
wall() {
  printf '{"call": "%s", "kind": "%s", "setting": "%s", "arm": "%s", "rc": %s, "wall_s": %s}\n' "$@" \
    | tee -a "$RUNS/logs/walls.jsonl"
}

# run_arm CALL SETTINGS TAG SPEC STEPS: one arm's 10 seeds in one program, its report in
# $RUNS/reports/TAG/ARM (a finished run and its evaluation under $RUNS are reused). SPEC is an
# arm name or NAME:field=value,... (an arm of its own); STEPS '-' for a policy that learns nothing.
run_arm() {
  local call=$1 setting=$2 tag=$3 spec=$4 steps=$5 arm=${4%%:*} how t0 rc
  if [ "$arm" = "$spec" ]; then how=(--arms "$arm"); else how=(--arms "$arm" --arm "$spec"); fi
  [ "$steps" = "-" ] || how+=(--steps "$steps")
  t0=$(date +%s%N)
  # WORLDS_PER_SEED (default: the experiment's, experiment.arms.Experiment.num_worlds) and COMPARE_ARGS
  # (extra options, e.g. "--eval-every 250") change every arm
  python -m eval.compare --num-seeds 10 --num-worlds "${WORLDS_PER_SEED:-512}" --episodes 64 --runs-dir "$RUNS" \
    --settings "$setting" "${how[@]}" ${COMPARE_ARGS:-} --out "$RUNS/reports/$tag/$arm" \
    > "$RUNS/logs/compare-$tag-$arm.log" 2>&1
  rc=$?
  wall "$call" arm "$tag" "$arm" "$rc" "$(since "$t0")"
  tail -3 "$RUNS/logs/compare-$tag-$arm.log"
}

# run_group CALL SETTINGS TAG ARM...: the arms in one comparison process (one compile cache; a
# learner's system and fair baseline trained as one program), each learning arm at its family's
# budget, one report for all in $RUNS/reports/TAG/call-CALL, one wall line (kind group) naming them
run_group() {
  local call=$1 setting=$2 tag=$3 t0 rc
  shift 3
  t0=$(date +%s%N)
  python -m eval.compare --num-seeds 10 --num-worlds "${WORLDS_PER_SEED:-512}" --episodes 64 --runs-dir "$RUNS" \
    --settings "$setting" --arms "$@" --family-budgets ${COMPARE_ARGS:-} --out "$RUNS/reports/$tag/call-$call" \
    > "$RUNS/logs/group-$tag-call-$call.log" 2>&1
  rc=$?
  wall "$call" group "$tag" "$*" "$rc" "$(since "$t0")"
  grep -v "^  \|it/s\|step/s" "$RUNS/logs/group-$tag-call-$call.log" | tail -40
}

# run_generalise CALL SETTINGS TAG ARM STEPS: the arm's finished run (trained first when it is not
# under $RUNS) evaluated on the held-out variations, its report in $RUNS/reports/generalise/ARM
run_generalise() {
  local call=$1 setting=$2 tag=$3 arm=$4 steps=$5 how=() t0 rc
  [ "$steps" = "-" ] || how+=(--steps "$steps")
  t0=$(date +%s%N)
  python -m eval.compare --generalise --num-seeds 10 --num-worlds "${WORLDS_PER_SEED:-512}" --episodes 64 --runs-dir "$RUNS" \
    --settings "$setting" --arms "$arm" "${how[@]}" --out "$RUNS/reports/generalise/$arm" \
    > "$RUNS/logs/generalise-$tag-$arm.log" 2>&1
  rc=$?
  wall "$call" generalise "$tag" "$arm" "$rc" "$(since "$t0")"
  tail -3 "$RUNS/logs/generalise-$tag-$arm.log"
}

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
  group)
    # bash docs/gpu_run.sh group SETTING ARM [ARM...]: the arms in one comparison process (one compile
    # cache; a learner's system and fair baseline trained as one program), each learning arm at its
    # family's budget, one report for all in $RUNS/reports/TAG/group, archived as the compare step's
    shift; setting=$1; shift
    IFS=, read -r n c lam <<< "$setting"; tag="n$n-k$c-lam$lam"
    run_group group "$setting" "$tag" "$@"
    archive "$setting"
    ;;
  generalise)
    # bash docs/gpu_run.sh generalise SETTING ARM STEPS: one generalisation of the paper's plan by
    # itself (STEPS '-' for a fixed policy), its arm trained first where its run is not under $RUNS;
    # archived as results-generalise-ARM.tgz
    setting=$2; arm=$3; steps=$4  # checked at the top
    IFS=, read -r n c lam <<< "$setting"; tag="n$n-k$c-lam$lam"
    run_generalise generalise "$setting" "$tag" "$arm" "$steps"
    archive "generalise-$arm"
    ;;
  fused)
    # bash docs/gpu_run.sh fused [ARGS]: a family's arms each alone, then as one program (bench fused)
    shift
    python -m bench fused "$@" --out "$OUT/bench_fused.json" 2>&1 | tee "$OUT/bench_fused.log"
    ;;
  worlds)
    # bash docs/gpu_run.sh worlds [ARGS]: time to solution at each of WORLDS (default 128 256 512
    # 1024) worlds per seed, first with the compile cache each size fills, then again warm while
    # the call has time (WARM_UNTIL_S, default 420 s since the first size began). ARGS go to bench
    # solution (the arm, steps, evaluation interval). One JSON and one log per run in $OUT.
    shift; t_call=$(date +%s)
    for pass in cold warm; do
      for w in ${WORLDS:-128 256 512 1024}; do
        if [ "$pass" = warm ] && [ $(( $(date +%s) - t_call )) -ge "${WARM_UNTIL_S:-420}" ]; then break 2; fi
        name=solution-w$(safe_name "$w")-$pass
        python -m bench solution --worlds "$w" "$@" --out "$OUT/$name.json" 2>&1 | tee "$OUT/$name.log" | tail -2
      done
    done
    ;;
  compare)
    # bash docs/gpu_run.sh compare SETTING ARM [ARM...]: each arm's 10 seeds in one program, one
    # report per arm (merged later with eval.compare --merge); STEPS (default 10000) sets the budget.
    # After every arm, everything so far is copied out as one archive, $OUT/results-SETTING.tgz
    # (SETTING through safe_name: 40,5,0.6 -> results-40_5_0.6.tgz).
    shift; setting=$1; shift
    IFS=, read -r n c lam <<< "$setting"; tag="n$n-k$c-lam$lam"
    for spec in "$@"; do
      run_arm compare "$setting" "$tag" "$spec" "${STEPS:-10000}"
      archive "$setting"
    done
    ;;
  distill)
    # bash docs/gpu_run.sh distill SETTING [ARGS]: the table's upper bound from the pqn-system run
    # of SETTING that a compare step trained under $RUNS (eval.distill ARGS), to $OUT/distill-TAG.json
    shift; setting=$1; shift
    IFS=, read -r n c lam <<< "$setting"; tag="n$n-k$c-lam$lam"
    python -m eval.distill "$RUNS/$tag/pqn-system" "$@" --out "$RUNS/distill/$tag" 2>&1 \
      | tee "$OUT/distill-$(safe_name "$tag").log" | tail -8
    cp "$RUNS/distill/$tag/distill.json" "$OUT/distill-$(safe_name "$tag").json"
    ;;
  paper)
    # bash docs/gpu_run.sh paper K: call K of the plan (python -m eval.compare --plan paper: every
    # (setting, arm) and generalisation of the paper's experiment, each call under 9 minutes), the
    # call's arms of one setting in one process.
    # Items whose report is already in $RUNS/reports are skipped, so a call cut short is rerun as
    # it is; the plan and its measured wall times go beside the report in the merge step.
    k=$2; t_call=$(date +%s%N)
    python -m eval.compare "${plan_args[@]}" --out "$RUNS/report" > "$RUNS/logs/plan.log" 2>&1 || { cat "$RUNS/logs/plan.log"; exit 1; }
    items=$(python -m eval.compare "${plan_args[@]}" --call "$k") || exit 1
    echo "call $k: $(echo "$items" | grep -c . ) item(s) to run"
    # the call's arms of each setting in one comparison process (run_group), then each generalisation
    for setting in $(awk '$1 == "arm" && !seen[$2]++ {print $2}' <<< "$items"); do
      tag=$(awk -v s="$setting" '$1 == "arm" && $2 == s {print $3; exit}' <<< "$items")
      run_group "$k" "$setting" "$tag" $(awk -v s="$setting" '$1 == "arm" && $2 == s {print $4}' <<< "$items")
      archive "call-$k"
    done
    while read -r kind setting tag arm steps; do
      [ "$kind" = generalise ] || continue
      run_generalise "$k" "$setting" "$tag" "$arm" "$steps"
      archive "call-$k"
    done <<< "$items"
    wall "$k" call - - 0 "$(since "$t_call")"
    archive "call-$k"
    ;;
  merge)
    # bash docs/gpu_run.sh merge: every report of $RUNS/reports (and PAPER_DONE) merged into
    # $RUNS/report with summary.md, generalisation.md and plan.md (estimated against measured
    # seconds); also runs on the CPU after the archives are unpacked into runs/gpu.
    python -m eval.compare --merge "$RUNS/reports" "${plan_args[@]}" --walls "$RUNS/logs/walls.jsonl" \
      --out "$RUNS/report" 2>&1 | tee "$RUNS/logs/merge.log"
    tar czf "$OUT/report.tgz" "$RUNS/report" "$RUNS/logs"
    ;;
  *)
    echo "unknown step '$1': allowed bench, scale, crossover, solution, worlds, compare, paper K, merge" >&2; exit 2
    ;;
esac
