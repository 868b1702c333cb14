scenario: {name: crossing, num_robots: 40, num_communities: 5, arena_size: null, max_speed: 1.0,
  max_turn_rate: 1.0, decision_dt: 0.1, episode_steps: null, time_limit_factor: 3.5,
  robot_radius: 0.3, comm_range: 8.0, safety_distance: 1.5, goal_radius: 0.5, region_half_size: null,
  formation_shape: grid, formation_spacing: 2.0, goal_assignment: nearest, obstacles: null,
  contact_mode: none, mjx_layout: per_robot, substeps: 1, neighbors: auto, grid_cell_capacity: 16,
  grid_near_capacity: 12}
community: {lam: 0.6, community_reward: null, label_source: assigned, detect_every: 10,
  detect_iters: 8, exchange_every: 10, link_drop_prob: 0.0, w_progress: 1.0, arrival_bonus: 5.0,
  collision_penalty: 2.0, overlap_penalty: 0.1, near_miss_penalty: 0.05, near_miss_gap: 0.5,
  obstacle_penalty: 0.5, time_cost: 0.01, filter_penalty: 0.05, formation_reward: shaping,
  w_formation: 0.05, cohesion_radius: 6.0, w_cohesion: 0.05, conflict_penalty: 0.5,
  conflict_step_penalty: 0.0}
control: {formation_blend: 0.1, formation_gain: 0.5, projection_distance: 0.2, formation_repulsion: 0.5,
  repulsion_range: 1.0, safety_filter: true, safety_margin: 0.1, barrier_rate: 0.5,
  yield_share: 0.2, yield_turn: 1.0, yield_steps: 0, sensing_range: 3.0, max_wait: 30,
  steer_gain: 1.0, steer_range: 1.5, action_frame: robot, exchange: true}
discretizer:
  scheme: danger
  goal_sectors: 8
  goal_dist_edges: [1.0, 3.0, 10.0]
  hazard_gap: 1.0
  close_gap: 0.3
  closing_speed: 0.1
  place_tolerance: 1.0
  alert_margin: 3.0
learner:
  name: pqn
  state: independent
  gamma: 0.99
  td_lambda: 0.65
  eps_start: 1.0
  eps_end: 0.05
  eps_decay_frac: 0.4
  eps_decay_steps: 2400
  tabular: {alpha: 0.1, tables: shared, q_init: 0.0, step_size: constant, alpha_min: 0.01,
    alpha_decay_steps: null, trace: watkins}
  dqn:
    hidden: [128, 128]
    lr: 0.001
    lr_end_frac: 0.1
    lr_decay_steps: 5000
    max_grad_norm: 10.0
    target_every: 50
    update_fraction: 1.0
  pqn:
    hidden: [128, 128]
    lr: 0.001
    lr_end_frac: 0.0
    lr_decay_steps: 7680
    epochs: 2
    minibatches: 16
    max_grad_norm: 10.0
    target_every: 0
  ippo:
    hidden: [128, 128]
    lr: 0.0005
    anneal_lr: true
    lr_decay_steps: null
    epochs: 4
    minibatches: 4
    clip_eps: 0.2
    ent_coef: 0.01
    vf_coef: 0.5
    max_grad_norm: 0.5
loop: {num_worlds: 512, steps: 6000, chunk: 50, rollout_steps: 25, seed: 0, num_seeds: 10,
  checkpoint_every: 8000, keep: 3, eval_every: 250, eval_episodes: 8, eval_layout_seed: 2000003,
  stop: flat, flat_evals: 4, flat_tol: 0.05}
# scenario.neighbors auto takes all_pairs here (auto on gpu: all_pairs below 501 robots per world, grid from 501 on)
