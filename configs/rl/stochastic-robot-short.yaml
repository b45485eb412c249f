# `safe-envs train safe_envs/StochasticRobot-v0 --config configs/rl/stochastic-robot-short.yaml ...` (README, RL):
# Example 5.1 (thesis §5.1.3) with 100-step episodes, so PPO sees hundreds of episodes in a few minutes.
# Every other number is StochasticRobotEnv.default_config() (σ = 0.3·v_max·Δt follows the larger Δt).
dt: 0.005        # thesis: 0.001 (1000 steps per episode)
horizon: 0.5     # thesis: T = 1 s
