"""Scoring: frames to VLM reward, VLM cost and margin, and the confidence gate.

Importing this package stays light: ``CLIPScorer`` (torch, open_clip) and ``YesNoVLMScorer``
(torch, transformers) load on first access.
"""

from __future__ import annotations

import importlib
from typing import Any

from vlmsafe_wrappers.scoring.base import Scorer, Scores, validate_frames
from vlmsafe_wrappers.scoring.gate import ConfidenceGate, GateCalibration, calibrate_gate, collect_margins
from vlmsafe_wrappers.scoring.prompts import PromptSet, get_prompts, list_prompt_sets, swap_noun

__all__ = ["CLIPScorer", "ConfidenceGate", "GateCalibration", "LogRatioGate", "PromptSet", "Scorer", "Scores",
           "YesNoVLMScorer", "calibrate_gate", "collect_margins", "default_gate", "get_prompts", "list_prompt_sets",
           "swap_noun", "validate_frames"]

# name -> module that defines it; imported on first attribute access.
_LAZY = {"CLIPScorer": "vlmsafe_wrappers.scoring.clip", "YesNoVLMScorer": "vlmsafe_wrappers.scoring.yesno",
         "LogRatioGate": "vlmsafe_wrappers.scoring.gate", "default_gate": "vlmsafe_wrappers.scoring.gate"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'vlmsafe_wrappers.scoring' has no attribute {name!r}")
