# 2026-12-22, this project's 2-core CPU (shared; load average 1-8), commits 1a556e0-320df8a (issue 36 step 3).
# The PQN community system whose greedy policy is distilled (2 seeds x 32 worlds x 6000 steps, 257 s):
JAX_PLATFORMS=cpu python -m train.train --agent pqn --num-robots 20 --num-communities 3 --lam 0.3 \
  --loop.num-worlds 32 --loop.steps 6000 --loop.num-seeds 2 --loop.eval-every 1000 --out runs/pqn-n20 \
  --keep 1 --no-tensorboard --no-progress
# Distilled into each state (distill-*.json). motion-speed ran with an unreachable turn edge (100 rad/s),
# the same partition as its --set form below; motion-nomove ran both ways with the same figures.
for s in danger motion; do
  JAX_PLATFORMS=cpu python -m eval.distill runs/pqn-n20 --episodes 16 --eval-episodes 32 --scheme $s
done
JAX_PLATFORMS=cpu python -m eval.distill runs/pqn-n20 --episodes 16 --eval-episodes 32 --scheme motion \
  --set turn_edge=null --out runs/pqn-n20/distill-motion-speed
JAX_PLATFORMS=cpu python -m eval.distill runs/pqn-n20 --episodes 16 --eval-episodes 32 --scheme motion \
  --set 'speed_edges=[]' turn_edge=null --out runs/pqn-n20/distill-motion-nomove
# Q(lambda) community system learned on each state (qlambda-*.md / .json):
common="--settings 20,3,0.3 --num-seeds 2 --num-worlds 64 --steps 4000 --episodes 16 --eval-every 500 \
  --loop.eval-episodes 8 --checkpoint-every 4000 --arms qlambda-system"
JAX_PLATFORMS=cpu python -m eval.compare $common --runs-dir runs/tab36 --out runs/tab36/report-danger
JAX_PLATFORMS=cpu python -m eval.compare $common --runs-dir runs/tab36-motion --discretizer.scheme motion \
  --out runs/tab36/report-motion
JAX_PLATFORMS=cpu python -m eval.compare $common --runs-dir runs/tab36-bearing --discretizer.scheme motion \
  --discretizer.speed-edges --discretizer.turn-edge None --out runs/tab36/report-bearing
# Formula 3 community system on motion (formula3-motion.*); danger's seeds 0 and 1 are in
# docs/results/cpu-n20-k3-lam0.3-tabular (community-system, same budget):
JAX_PLATFORMS=cpu python -m eval.compare --settings 20,3,0.3 --num-seeds 2 --num-worlds 64 --steps 4000 --episodes 16 \
  --eval-every 500 --loop.eval-episodes 8 --checkpoint-every 4000 --runs-dir runs/tab36-motion --arms community-system \
  --discretizer.scheme motion --out runs/tab36/report-f3-motion
