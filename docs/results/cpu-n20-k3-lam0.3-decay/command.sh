# 2026-12-25, this project's 2-core CPU (shared with other jobs: walls are not comparable), commit 35ebf29
# (the motion row ran from its working tree, which that commit holds unchanged).
C="--settings 20,3,0.3 --num-seeds 2 --num-worlds 64 --steps 4000 --episodes 16 --eval-every 500 --loop.eval-episodes 8 --checkpoint-every 4000"
# qlambda-motion-decay: the built-in arm, whose tables now train on motion with the decay step size (338 s)
JAX_PLATFORMS=cpu python -m eval.compare $C --arms qlambda-system --runs-dir runs/cpu-decay/motion --out runs/cpu-decay/report-motion
# qlambda-danger-decay: the same arm on the danger state (229 s)
T="learner.name=tabular,learner.td_lambda=0.9,loop.rollout_steps=25,control.formation_blend=0.1,control.safety_filter=true,control.exchange=true,learner.tabular.step_size=decay,discretizer.scheme=danger"
JAX_PLATFORMS=cpu python -m eval.compare $C --arms qlambda-danger-decay --arm "qlambda-danger-decay:$T,learner.state=community" \
  --runs-dir runs/cpu-decay/danger --out runs/cpu-decay/report-danger
# qlambda-danger-decay-5seeds: that arm and its fair baseline, 5 seeds each, one program (717 s)
JAX_PLATFORMS=cpu python -m eval.compare ${C/--num-seeds 2/--num-seeds 5} \
  --arms qlambda-danger-decay-system qlambda-danger-decay-fair-baseline-system \
  --arm "qlambda-danger-decay-system:$T,learner.state=community" "qlambda-danger-decay-fair-baseline-system:$T,learner.state=independent" \
  --pair qlambda-danger-decay-system:qlambda-danger-decay-fair-baseline-system --runs-dir runs/cpu-decay/danger5 --out runs/cpu-decay/report-danger5
