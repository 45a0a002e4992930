"""Batch and output keys shared by the policies, the training data pipeline and the evaluators.

They are DP3's own names (``point_cloud``, ``agent_pos``, ``action``), so a batch built here can
be fed to the original DP3 code and back.
"""

from __future__ import annotations

OBS_POINT_CLOUD = "point_cloud"
"""Observed point clouds, ``(B, T, N, 3) float32`` world-frame xyz in metres (DP3 drops rgb)."""

OBS_STATE = "agent_pos"
"""Observed proprioception (the contract's ``data/state``), ``(B, T, Ds) float32``."""

ACTION = "action"
"""Contract actions, ``(B, T, Da) float32`` (absolute world-frame pose columns + gripper)."""

ACTION_PRED = "action_pred"
"""The whole predicted horizon returned by ``predict_action``, ``(B, horizon, Da) float32``."""

OBS_KEYS = (OBS_POINT_CLOUD, OBS_STATE)
"""Observation keys, in the order the encoder concatenates their features."""

NORMALIZED_KEYS = (OBS_POINT_CLOUD, OBS_STATE, ACTION)
"""Keys the min-max normaliser is fitted on (each separately, per last-axis channel)."""
