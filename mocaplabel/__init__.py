"""mocaplabel: per-frame labelling of optical motion-capture marker clouds.

The core is pure computation on numpy arrays; files, databases and transports stay at the edges.
The public API is the names below (each loaded on first use, so ``import mocaplabel`` stays cheap)::

    import mocaplabel as ml
    model = ml.load_model("gait.model")
    labeller = ml.Labeller(model, ml.LabellingOptions(temporal=True))
    labels = labeller.label_trial(ml.read_trial("capture.c3d"))
    print(labels.to_json()["coverage"])
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

# public name -> (module, attribute)
_PUBLIC = {
    "read_trial": ("mocaplabel.io", "read_trial"),
    "write_labelled_c3d": ("mocaplabel.io", "write_labelled_c3d"),
    "load_marker_model": ("mocaplabel.markers", "load_marker_model"),
    "train": ("mocaplabel.training", "train"),
    "TrainConfig": ("mocaplabel.training", "TrainConfig"),
    "load_model": ("mocaplabel.model_io", "load"),
    "save_model": ("mocaplabel.model_io", "save"),
    "Labeller": ("mocaplabel.labelling", "Labeller"),
    "LabellingOptions": ("mocaplabel.labelling", "LabellingOptions"),
    "TrialLabels": ("mocaplabel.labelling", "TrialLabels"),
    "FrameLabels": ("mocaplabel.labelling", "FrameLabels"),
    "Trial": ("mocaplabel.trial", "Trial"),
    "MocapError": ("mocaplabel.errors", "MocapError"),
}

__all__ = ["__version__", *sorted(_PUBLIC)]


def __getattr__(name: str) -> Any:
    try:
        module, attr = _PUBLIC[name]
    except KeyError:
        raise AttributeError(f"module 'mocaplabel' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_PUBLIC})
