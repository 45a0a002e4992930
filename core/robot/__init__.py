"""Robot model (pinocchio kinematics, IK) and cheap collision geometry for planning."""

from .collision import (
    CollisionChecker,
    SceneObstacles,
    SphereModel,
    fit_spheres,
    sphere_model,
)
from .model import PANDA_HOME, IKResult, RobotConfig, RobotModel

__all__ = [
    "PANDA_HOME",
    "CollisionChecker",
    "IKResult",
    "RobotConfig",
    "RobotModel",
    "SceneObstacles",
    "SphereModel",
    "fit_spheres",
    "sphere_model",
]
