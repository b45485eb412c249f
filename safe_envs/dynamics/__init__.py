"""Control-affine dynamics models and numerical integrators."""

from safe_envs.dynamics.integrators import euler_maruyama_step, euler_step, rk4_step
from safe_envs.dynamics.model import ControlAffineModel

__all__ = ["ControlAffineModel", "euler_step", "rk4_step", "euler_maruyama_step"]
