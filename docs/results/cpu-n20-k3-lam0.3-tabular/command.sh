C="learner.name=tabular,control.formation_blend=0.1,control.safety_filter=True,control.exchange=True"
python -m eval.compare --settings 20,3,0.3 --num-seeds 5 --num-worlds 64 --steps 4000 --episodes 16 --eval-every 500 \
  --loop.eval-episodes 8 --checkpoint-every 4000 --runs-dir runs/cpu-tab --arms community-system fair-baseline-system \
  --arm "community-pertr:$C,learner.state=community,learner.tabular.step_size=per_transition" \
        "fair-pertr:$C,learner.state=independent,learner.tabular.step_size=per_transition" \
        "community-decay:$C,learner.state=community,learner.tabular.step_size=decay" \
        "fair-decay:$C,learner.state=independent,learner.tabular.step_size=decay" \
  --pair community-pertr:fair-pertr community-decay:fair-decay community-pertr:community-system community-decay:community-system
