# Table 1 (`table1`) with the 60 s episode (600 decisions) every result before this version was
# made with: the regime in which no learner brings communities in (docs/GUIDE.md, "Defaults and Table 1").
scenario:
  arena_size: 50.0
  num_robots: 30
  num_communities: 3
  max_speed: 1.0
  max_turn_rate: 1.0
  decision_dt: 0.1
  episode_steps: 600
community:
  lam: 0.4
learner:
  name: tabular
  state: community
  gamma: 0.95
  tabular:
    alpha: 0.1
loop:
  steps: 10000
