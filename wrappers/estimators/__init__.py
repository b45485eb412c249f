"""Online estimators (adaptation laws) queried by robust-adaptive conditions."""

from wrappers.estimators.base import Estimator

__all__ = ["Estimator", "ESTIMATORS", "describe_estimators"]


#: estimator name → one-line description (the classes live in this package's modules)
ESTIMATORS: dict[str, str] = {}


def describe_estimators() -> dict[str, str]:
    return dict(ESTIMATORS)
