"""IK learners: the cross-point decomposition (config, fitting, solving, the nominal
functions) and the paper's direct ("standard") control (standard.py)."""

from .config import DecomposedConfig
from .fitting import DecomposedLearner, estimate_tool_offset, fill_by_extrapolation
from .nominal import nominal_ik
from .solving import DecomposedIK

__all__ = ["DecomposedConfig", "DecomposedIK", "DecomposedLearner", "estimate_tool_offset",
           "fill_by_extrapolation", "nominal_ik"]
