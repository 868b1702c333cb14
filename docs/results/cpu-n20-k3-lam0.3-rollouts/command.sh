# The rollout learners' CPU form at 20/3/0.3 (commit 474a752; 2-core CPU, AMD EPYC, shared with other jobs):
# one arm per invocation, each 5 seeds in one program, then merged with the committed DQN and tabular reports.
# (qlambda-system ran as --arms qlambda-system qlambda-fair-baseline-system --out runs/cpu-rollouts/report-qlambda; its fair baseline was stopped unfinished)
for arm in qlambda-system pqn-system ippo-system; do
  JAX_PLATFORMS=cpu python -m eval.compare --settings 20,3,0.3 --num-seeds 5 --num-worlds 64 --steps 4000 --episodes 16 \
    --eval-every 500 --loop.eval-episodes 8 --checkpoint-every 4000 --runs-dir runs/cpu-rollouts \
    --arms $arm --out runs/cpu-rollouts/report-$arm
done
python -m eval.compare --merge runs/cpu-rollouts/report-qlambda runs/cpu-rollouts/report-pqn-system \
  runs/cpu-rollouts/report-ippo-system docs/results/cpu-n20-k3-lam0.3-systems docs/results/cpu-n20-k3-lam0.3-tabular \
  --out docs/results/cpu-n20-k3-lam0.3-rollouts
