# 2026-12-16, this project's 2-core CPU (jax 0.10.2). community-system and fair-baseline-system reuse the
# runs of docs/results/cpu-n20-k3-lam0.3-tabular (re-evaluated by this code: 0.775 and 0.800 against 0.767
# and 0.783 there; the same checkpoints on an env whose pairwise sums were reordered by the grid change)
C="learner.name=tabular,control.formation_blend=0.1,control.safety_filter=True,control.exchange=True"
python -m eval.compare --settings 20,3,0.3 --num-seeds 5 --num-worlds 64 --steps 4000 --episodes 16 --eval-every 500 \
  --loop.eval-episodes 8 --checkpoint-every 4000 --runs-dir runs/cpu-tab2 --arms community-system fair-baseline-system \
  --arm "community-optimistic:$C,learner.state=community,learner.tabular.q_init=10.0" \
        "fair-optimistic:$C,learner.state=independent,learner.tabular.q_init=10.0" \
  --pair community-optimistic:fair-optimistic community-optimistic:community-system fair-optimistic:fair-baseline-system
