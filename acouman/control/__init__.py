"""Control: models, discretisation, LQR, Kalman predictor, saturation, collision avoidance,
the sphere controller and reference trajectories."""

from ..shaping import FieldTargets
from .kalman import DelayedKalmanPredictor, steady_state_gain
from .lqr import THESIS_Q, dlqr_gain, r_for_no_saturation
from .spheres import SphereController, SphereControllerConfig, repulsion, saturate_2d
from .targets import Controller
from .trajectories import Trajectory, double_link, hold, infinity, switching

__all__ = [
    "Controller", "DelayedKalmanPredictor", "FieldTargets",
    "SphereController", "SphereControllerConfig", "THESIS_Q",
    "Trajectory", "dlqr_gain", "double_link", "hold", "infinity", "r_for_no_saturation",
    "repulsion", "saturate_2d", "steady_state_gain", "switching",
]
