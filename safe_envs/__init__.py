"""safe-envs: Gymnasium/PettingZoo environments of the thesis case studies.

``import safe_envs`` registers every env id under the ``safe_envs/`` namespace.
"""

from safe_envs.env import SafeControlEnv
from safe_envs.errors import ConfigError, InvalidActionError, MissingModelTermError, SafeEnvsError, UnknownNameError
from safe_envs.registration import env_ids, parallel_env_ids, register_envs
from safe_envs.spec import SafetySpec
from safe_envs.constraints import Constraint

register_envs()

__version__ = "0.1.0"

__all__ = [
    "SafeControlEnv",
    "SafetySpec",
    "Constraint",
    "SafeEnvsError",
    "ConfigError",
    "InvalidActionError",
    "MissingModelTermError",
    "UnknownNameError",
    "env_ids",
    "parallel_env_ids",
    "register_envs",
]
