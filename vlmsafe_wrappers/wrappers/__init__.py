"""Gymnasium wrappers, one concern each; compose them by hand or with ``vlmsafe_wrappers.wrap``.

With them, the held-out seed pools (``HeldOutSeeds``) and the aliasing check (``find_aliases``)
that keep evaluation seeds out of training.
"""

from vlmsafe_wrappers.wrappers.cost_budget import CostBudget, SafetyGymnasiumStep
from vlmsafe_wrappers.wrappers.held_out_seeds import AliasReport, HeldOutSeeds, find_aliases
from vlmsafe_wrappers.wrappers.render_frame import RenderFrame, resize_frame
from vlmsafe_wrappers.wrappers.seed_schedule import SeedSchedule
from vlmsafe_wrappers.wrappers.unclipped_actions import UnclippedActions
from vlmsafe_wrappers.wrappers.vector_vlm_score import VectorVLMScore
from vlmsafe_wrappers.wrappers.vlm_score import VLMScore
from vlmsafe_wrappers.wrappers.vlm_shaping import VLMShaping

__all__ = ["AliasReport", "CostBudget", "HeldOutSeeds", "RenderFrame", "SafetyGymnasiumStep", "SeedSchedule",
           "UnclippedActions", "VLMScore", "VLMShaping", "VectorVLMScore", "find_aliases", "resize_frame"]
