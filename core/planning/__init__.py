"""Joint-space motion planning (OMPL) and end-effector-uniform retiming."""

from .planner import (
    PLANNERS,
    PlannerConfig,
    PlanningError,
    UniformTiming,
    densify,
    ee_path_length,
    plan_joint_path,
    plan_segment,
    retime_uniform,
    scaled_frame_count,
)

__all__ = [
    "PLANNERS",
    "PlannerConfig",
    "PlanningError",
    "UniformTiming",
    "densify",
    "ee_path_length",
    "plan_joint_path",
    "plan_segment",
    "retime_uniform",
    "scaled_frame_count",
]
