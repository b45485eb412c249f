# safe_envs/ShootTheGap-v0: ShootTheGapEnv.default_config() (override any key with --config FILE)
dt: 0.0001
horizon: 4.0
integrator: euler
normalize_actions: false
filter_facts:
  relaxed_rows:
    relaxation:
      delta_min: 1.0
      weight: 10.0
  clf:
    clf:
      settling_time: 4.0
      mu: 5.0
      weight: 100.0
filters: {}
agent:
  name: zero
regressor: full_rank
u_max: 2.5
k_delta: 0.8333333333333334
f1: 1.0
f2: 4.0
a: 0.5
rank_deficient_gain: 1.0
theta_true:
- -1.0
- 1.0
theta_bounds:
- - -10.0
  - -10.0
- - 10.0
  - 10.0
ellipse_centers:
- - 1.0
  - -6.0
- - 1.0
  - 4.0
ellipse_axes:
- 1.0
- 4.99
clf_gain: 1.0
goal:
- 0.0
- 0.0
goal_tolerance: 0.1
initial_state:
- 2.0
- -2.0
initial_state_noise: 0.0
