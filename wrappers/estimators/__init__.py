"""Online estimators (adaptation laws) queried by robust-adaptive conditions."""

from wrappers.estimators.base import Estimator

__all__ = ["Estimator", "ESTIMATORS", "describe_estimators"]


#: estimator name → one-line description (the classes live in this package's modules)
ESTIMATORS: dict[str, str] = {
    "fxts-filter": "FxTS law (3.22) on the filtered regression (3.18)-(3.21), Theorem 3.3 (BLA)",
    "fxts-perfect-rate": "FxTS law (3.35) on the perfect rate measurement (3.25), Theorem 3.4 (PRO); reads the env's perfect rate sensor",
    "fxts-finite-difference": "FxTS law (3.35) on (3.25) with a finite-difference rate from state measurements",
    "fxts-predictor": "FxTS law (3.35) on the state predictor (3.26)-(3.32), Theorem 3.4",
    "acbf-clf-gradient": "aCLF gradient adaptation (Taylor & Ames [32], TAY)",
    "racbf-gradient": "RaCBF gradient adaptation clipped to Θ (Lopez et al. [198], LOP)",
    "racbf-smid": "RaCBF adaptation with set-membership identification of Θ (Lopez et al. [198], LSM)",
    "l1-piecewise-constant": "piecewise-constant disturbance estimate with error bound (Zhao et al. [87], ZHA)",
    "sp": "state-predictor FxT law (3.26)-(3.35) with the quadrotor gains (§3.4.2.2), bound (3.33) + T_w and Theorem 4.1 (sp-cbf)",
    "frozen": "no adaptation: θ̂ held at θ̂(0), η held at the width of Θ (0-CW) or at 0 (robust-cbf)",
}


def describe_estimators() -> dict[str, str]:
    return dict(ESTIMATORS)
