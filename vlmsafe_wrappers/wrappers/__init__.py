"""Gymnasium wrappers, one concern each; compose them by hand or with ``vlmsafe_wrappers.wrap``."""

from vlmsafe_wrappers.wrappers.cost_budget import CostBudget
from vlmsafe_wrappers.wrappers.render_frame import RenderFrame, resize_frame
from vlmsafe_wrappers.wrappers.seed_schedule import SeedSchedule

__all__ = ["CostBudget", "RenderFrame", "SeedSchedule", "resize_frame"]
