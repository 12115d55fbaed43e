"""LabellingOptions: what a caller may ask of a labelling, decided and checked once, against the model.

Every default lives here. A caller names only what it wants different: rule overrides (by the names of
:class:`~mocaplabel.model.LabellingRules`; unnamed rules are the model file's), subject adaptation
(unset: on whenever the model can adapt), temporal consolidation and its tracklets, and the node budget.
:func:`resolve` turns options plus a model into the concrete settings a :class:`Labeller` runs with, or
refuses them with one :class:`OptionsError` naming what is wrong and what to do.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Any

from ..errors import MocapError, ModelFormatError
from ..model import LabellingModel, LabellingRules
from ..solver import NODE_BUDGET

TRACKLETS = ("auto", "channels", "nearest")
# rules that act only inside the occlusion search; asking for one without it is a contradiction
_OCCLUSION_ONLY = ("min_support", "min_margin", "occlusion_ratio", "verify_markers", "max_hidden",
                   "occlusion_labellings")


class OptionsError(MocapError):
    """Labelling options are unknown, contradictory, or ask for what the model cannot do."""


class UnsupportedOptionError(OptionsError):
    """Valid options that this model cannot honour (it lacks what they need: a transport answers with a
    precondition failure, not a bad request)."""


@dataclass(frozen=True)
class LabellingOptions:
    """What to change from the model's own labelling (all optional).

    rules: overrides of the model's :class:`~mocaplabel.model.LabellingRules`, by field name.
    adapt_subject: check a trial's labels against its own person (None: yes when the model can adapt:
    an occlusion-search model with a fitted subject prior; a single frame never adapts).
    temporal: consolidate a trial over time; tracklets ("auto", "channels", "nearest") and gate (mm,
    None: from the frame rate) only with it. node_budget: search nodes per frame and solver.
    """

    rules: Mapping[str, Any] = field(default_factory=dict)
    adapt_subject: bool | None = None
    temporal: bool = False
    tracklets: str = "auto"
    gate: float | None = None
    node_budget: int = NODE_BUDGET

    def __post_init__(self) -> None:
        if not isinstance(self.rules, Mapping):
            raise OptionsError(f"rules must map rule names to values, not be a {type(self.rules).__name__}")
        object.__setattr__(self, "rules", MappingProxyType(dict(self.rules)))

    @classmethod
    def with_rules(cls, rules: LabellingRules, **options: Any) -> LabellingOptions:
        """Options that label with exactly ``rules`` (every field but ``adapt_subject``, an option)."""
        fields = rules.to_dict()
        fields.pop("adapt_subject")
        return cls(rules=fields, **options)

    def __hash__(self) -> int:
        return hash((tuple(sorted(self.rules.items())), self.adapt_subject, self.temporal, self.tracklets,
                     self.gate, self.node_budget))


@dataclass(frozen=True)
class Resolved:
    """Options made concrete for one model: ``rules`` the full rule set (``adapt_subject`` decided),
    the rest as in :class:`LabellingOptions` with every default filled in."""

    rules: LabellingRules
    adapt_subject: bool
    temporal: bool
    tracklets: str
    gate: float | None
    node_budget: int


def adaptation_refusal(model: LabellingModel, rules: LabellingRules) -> str | None:
    """Why ``model`` under ``rules`` cannot adapt to the subject, or None when it can: the one place
    that answers "can this model adapt?"."""
    if not rules.occlusion_search:
        return "it is not an occlusion-search model (train one with `mocaplabel train --occlusion-search`)"
    if model.subject_prior is None:
        return "it has no fitted subject prior (train it from 2 or more subjects)"
    return None


def require_adaptable(model: LabellingModel, rules: LabellingRules) -> None:
    """Raise :class:`OptionsError` unless ``model`` under ``rules`` can adapt to the subject."""
    refusal = adaptation_refusal(model, rules)
    if refusal:
        raise UnsupportedOptionError("subject adaptation needs an occlusion-search model with a subject "
                                     f"prior; this model cannot adapt: {refusal}")


def resolve(model: LabellingModel, options: LabellingOptions) -> Resolved:
    """The settings ``options`` give on ``model``, checked; raises :class:`OptionsError`."""
    names = set(LabellingRules.__dataclass_fields__) - {"adapt_subject"}
    unknown = sorted(set(options.rules) - names)
    if unknown:
        hint = " (use the adapt_subject option)" if "adapt_subject" in unknown else ""
        raise OptionsError(f"unknown labelling rule(s) {', '.join(unknown)}{hint}; known: "
                           f"{', '.join(sorted(names))}")
    rules = model.rules  # checked when the model was loaded
    if options.rules:
        try:  # the model file's checks: the compiled searches size arrays and budgets from these numbers
            rules = LabellingRules.from_dict({**rules.to_dict(), **options.rules})
        except ModelFormatError as exc:
            raise OptionsError(str(exc).replace("labelling rule", "option")) from None
    if not rules.occlusion_search:
        asked = [k for k in _OCCLUSION_ONLY if k in options.rules and options.rules[k] != getattr(
            LabellingRules(), k)]
        if asked:
            raise OptionsError(f"{', '.join(asked)} act(s) only in the occlusion search, which is off: "
                               "set occlusion_search too, or leave them out")
    if rules.verify_markers and model.verifier is None:
        raise UnsupportedOptionError("verify_markers needs a model with a fitted verifier "
                                     "(mocaplabel.verify)")
    if options.adapt_subject not in (None, True, False):
        raise OptionsError(f"adapt_subject must be true, false or unset, not {options.adapt_subject!r}")
    if options.adapt_subject:
        require_adaptable(model, rules)
    adapt = options.adapt_subject if options.adapt_subject is not None else \
        adaptation_refusal(model, rules) is None
    if options.tracklets not in TRACKLETS:
        raise OptionsError(f"tracklets must be one of {', '.join(TRACKLETS)}, not {options.tracklets!r}")
    gate = options.gate
    if gate is not None and (isinstance(gate, bool) or not isinstance(gate, int | float)
                             or not math.isfinite(gate) or gate <= 0):
        raise OptionsError(f"gate must be a positive number of mm, not {gate!r}")
    if not options.temporal and (gate is not None or options.tracklets != "auto"):
        raise OptionsError("tracklets and gate shape temporal consolidation, which is off: ask for temporal "
                           "too, or leave them out")
    budget = options.node_budget
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise OptionsError(f"node_budget must be a positive whole number of nodes, not {budget!r}")
    if rules.adapt_subject != adapt:
        rules = replace(rules, adapt_subject=adapt)
    gate = None if gate is None else float(gate)
    return Resolved(rules, adapt, bool(options.temporal), options.tracklets, gate, budget)
