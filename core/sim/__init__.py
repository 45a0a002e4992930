"""ManiSkill simulation for DockAnywhere: dock environments, scripted experts, recording,
open-loop replay with point-cloud fidelity metrics, success-only validation of augmented
datasets, and policy evaluation.

Importing this package is cheap; the simulator (mani-skill, sapien, torch) loads on first use
of a name below. Install it with ``scripts/setup_sim.sh``.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "CameraSetup": "envs",
    "NOMINAL_DOCK": "envs",
    "make_env": "envs",
    "camera_params": "envs",
    "register_dock_envs": "envs",
    "world_to_base": "control",
    "base_to_world": "control",
    "pd_ee_pose_action": "control",
    "Workspace": "observe",
    "record": "record",
    "replay": "replay",
    "keep_successes": "validate",
    "Policy": "evaluate",
    "ScriptedPolicy": "evaluate",
    "ReplayPolicy": "evaluate",
    "evaluate": "evaluate",
    "EvalPlan": "evaluate",
    "ObsSpec": "evaluate",
    "EvalReport": "evaluate",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
