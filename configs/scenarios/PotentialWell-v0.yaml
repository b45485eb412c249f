# safe_envs/PotentialWell-v0: PotentialWellEnv.default_config() (override any key with --config FILE)
dt: 0.01
horizon: 10.0
integrator: euler
normalize_actions: false
filter_facts:
  consolidated:
    alpha: cubic:0.1
    w0: 2.38
    w_min: 0.01
    w_max: 50.0
    adaptation:
      gain: 100.0
      barrier: 1.0
      cost_weights: 1.0
      desired_weights: constraint-values
      eta_mu: 0.01
      eta_nu: 0.01
      filter_bandwidth: 50.0
filters: {}
agent:
  name: sinusoid-tracker
  gain: 2.0
  damping: 0.5
well_position: 1.5616
u_max: 1.0
state_limit: 2.0
divergence_limit: 10.0
initial_state: 0.0
reference_amplitude: 4.0
reference_period: 5.0
reference_phase: 0.0
