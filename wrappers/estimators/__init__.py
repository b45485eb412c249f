"""Online estimators (adaptation laws) queried by robust-adaptive conditions; their names are in
:data:`wrappers.registry.ESTIMATORS`."""

from wrappers.estimators.base import Estimator

__all__ = ["Estimator"]
