# safe_envs/StochasticRobot-v0: StochasticRobotEnv.default_config() (override any key with --config FILE)
dt: 0.001
horizon: 1.0
integrator: euler
normalize_actions: false
filter_facts:
  stochastic:
    alpha: 0.1
    beta: 0.01
  risk_aware:
    rho_d: 0.01
    gamma: 0.5
filters: {}
agent:
  name: proportional
  gain: 2.0
v_max: 10.0
safe_radius: 1.0
goal:
- 2.0
- 2.0
goal_radius: 0.25
initial_state:
- 0.7071067811865475
- 0.0
noise_fraction: 0.3
sigma: null
noise_convention: per_step
model_diffusion: stated
