"""Gymnasium wrappers, one concern each; compose them by hand or with ``vlmsafe_wrappers.wrap``."""

from vlmsafe_wrappers.wrappers.cost_budget import CostBudget, SafetyGymnasiumStep
from vlmsafe_wrappers.wrappers.render_frame import RenderFrame, resize_frame
from vlmsafe_wrappers.wrappers.seed_schedule import SeedSchedule
from vlmsafe_wrappers.wrappers.vector_vlm_score import VectorVLMScore
from vlmsafe_wrappers.wrappers.vlm_score import VLMScore
from vlmsafe_wrappers.wrappers.vlm_shaping import VLMShaping

__all__ = ["CostBudget", "RenderFrame", "SafetyGymnasiumStep", "SeedSchedule", "VLMScore", "VLMShaping", "VectorVLMScore", "resize_frame"]
