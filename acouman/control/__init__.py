"""Control: models, discretisation, LQR, Kalman predictor, saturation, collision avoidance,
the sphere controller and reference trajectories."""

from ..models import CONTROL_PERIOD, DEAD_ZONE, SPHERE_AMPLITUDE, SPHERE_GRADIENT, AxisModel
from .kalman import DelayedKalmanPredictor, steady_state_gain
from .lqr import THESIS_Q, dlqr_gain, r_for_no_saturation
from .spheres import FieldTargets, SphereController, SphereControllerConfig, repulsion, saturate_2d
from .trajectories import TRAJECTORIES, Trajectory, double_link, hold, infinity, switching

__all__ = [
    "AxisModel", "CONTROL_PERIOD", "DEAD_ZONE", "DelayedKalmanPredictor", "FieldTargets",
    "SPHERE_AMPLITUDE", "SPHERE_GRADIENT", "SphereController", "SphereControllerConfig", "THESIS_Q",
    "TRAJECTORIES", "Trajectory", "dlqr_gain", "double_link", "hold", "infinity", "r_for_no_saturation",
    "repulsion", "saturate_2d", "steady_state_gain", "switching",
]
