"""Labelling: the one :class:`Labeller`, its :class:`LabellingOptions`, its result, and the strategies
it runs (labelling matrix, occlusion search, subject adaptation, temporal consolidation)."""

from .labeller import Labeller, LabellingStream
from .options import NODE_BUDGET, LabellingOptions, OptionsError, UnsupportedOptionError
from .result import FrameLabels, TrialLabels

__all__ = ["NODE_BUDGET", "FrameLabels", "Labeller", "LabellingOptions", "LabellingStream", "OptionsError",
           "TrialLabels", "UnsupportedOptionError"]
