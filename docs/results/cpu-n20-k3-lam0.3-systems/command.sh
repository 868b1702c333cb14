# 2026-12-16, this project's 2-core CPU (jax 0.10.2); controller and dqn-system reuse the runs of
# docs/results/cpu-n20-k3-lam0.3-regime (re-evaluated by this code: 0.775 there, 0.783 here, the
# same checkpoints on an env whose pairwise sums were reordered by the neighbour-grid change)
python -m eval.compare --settings 20,3,0.3 --num-seeds 5 --num-worlds 64 --steps 4000 --episodes 16 \
  --eval-every 1000 --loop.eval-episodes 8 --checkpoint-every 4000 --runs-dir runs/cpu-pairs \
  --arms controller dqn-system dqn-fair-baseline-system dqn-baseline-system
