# safe_envs/DoubleIntegratorLemniscate-v0: DoubleIntegratorLemniscateEnv.default_config() (override any key with --config FILE)
dt: 0.001
horizon: 10.0
integrator: euler
normalize_actions: false
filter_facts:
  koopman:
    alpha: 1.0
  exponential:
    l0: 1.0
    l1: 2.0
filters: {}
agent:
  name: lemniscate-tracker
u_max: 100.0
obstacle_centers:
- - -2.5
  - 0.0
- - 2.0
  - -1.0
obstacle_radius: 1.5
reference:
  amplitude: 4.0
  omega: 0.6283185307179586
wind:
  drag: 1.0
  bound: 10.0
  amplitude: 3.0
  length_scale: 2.0
  n_modes: 32
measurement_noise:
  state_std: 0.0
  rate_std: 0.0
initial_state: null
