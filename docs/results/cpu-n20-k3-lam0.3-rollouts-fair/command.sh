# The fair baselines of the rollout learners, CPU form at 20/3/0.3 (commit 2fc1375; 2-core CPU, AMD EPYC
# family 25 model 1, nothing else running), merged with the rollout systems' report (commit 474a752).
# The systems ran before the CPU physics used XLA's own Cholesky (commq_mjx/_mjx.py), the fair baselines
# after it: the two sides differ in floating-point rounding of the physics as well as in the state.
# (pqn-fair-baseline-system ran with --runs-dir runs/cpu-rollouts, the two others as below.)
for arm in pqn-fair-baseline-system ippo-fair-baseline-system qlambda-fair-baseline-system; do
  JAX_PLATFORMS=cpu python -m eval.compare --settings 20,3,0.3 --num-seeds 5 --num-worlds 64 --steps 4000 --episodes 16 \
    --eval-every 500 --loop.eval-episodes 8 --checkpoint-every 4000 --runs-dir runs/cpu-rollouts2 \
    --arms $arm --out runs/cpu-rollouts2/report-$arm
done
python -m eval.compare --merge docs/results/cpu-n20-k3-lam0.3-rollouts runs/cpu-rollouts2/report-pqn-fair-baseline-system \
  runs/cpu-rollouts2/report-ippo-fair-baseline-system runs/cpu-rollouts2/report-qlambda-fair-baseline-system \
  --out docs/results/cpu-n20-k3-lam0.3-rollouts-fair
