# The paper's Table 1, exactly where it gives a value, with the paper's learner (`--config table1`;
# flags go on top: `--config table1 --agent pqn` is the deep variant). Table 1 gives no
# episode length: the derived time limit stays (`table1-60s` is the 60 s episode of earlier rounds).
# Where the defaults depart from it and why: docs/GUIDE.md, "Defaults and Table 1".
scenario:
  arena_size: 50.0      # 50 m x 50 m
  num_robots: 30        # 20-40
  num_communities: 3    # 3-5
  max_speed: 1.0        # m/s
  max_turn_rate: 1.0    # rad/s
  decision_dt: 0.1      # s
community:
  lam: 0.4              # 0.3-0.6
learner:
  name: tabular         # the paper's learner (Formula 3); `--agent pqn` for the deep one
  state: community      # s_i = [x_i, community mean] (Formula 1)
  gamma: 0.95           # discount factor
  tabular:
    alpha: 0.1          # learning rate
loop:
  steps: 10000          # 5,000-10,000
