"""Visuomotor policies trained on contract datasets (torch; not imported by the service)."""

from .constants import ACTION, ACTION_PRED, OBS_POINT_CLOUD, OBS_STATE

__all__ = ["ACTION", "ACTION_PRED", "OBS_POINT_CLOUD", "OBS_STATE"]
