"""What a converted sample's action (``ue``, ``move``) is: the label of a data set.

``recorded``: the decision in the bag (``/uav/relay``); ``expert``: the expert's decision on the
recorded state, by the vectorised expert (``unvail_policy.dagger.relabel_with_expert`` over
``unvail_model.expert.expert_ue_batch``): how DAgger labels the states a learner visited. The
provenance's ``label`` entry says which, and for ``expert`` how often the recorded decision
already was the expert's.
"""

from __future__ import annotations

from unvail_model.config import ScenarioConfig
from unvail_model.samples import Samples
from unvail_policy.dagger import relabel_with_expert

from ..bags.errors import BagContentError

__all__ = ["LABELS", "check_label", "label_samples"]

#: What a sample's action can be (``unvail dataset --label``).
LABELS = ("recorded", "expert")


def check_label(label: str) -> None:
    """Raise ``BagContentError`` unless ``label`` is one of ``LABELS``."""
    if label not in LABELS:
        raise BagContentError(f"label = {label!r}; choose one of {', '.join(LABELS)}")


def label_samples(samples: Samples, label: str, scenario: ScenarioConfig) -> Samples:
    """``samples`` (as converted, with the recorded decisions) labelled by ``label``."""
    check_label(label)
    if label == "expert":
        return relabel_with_expert(samples, scenario)
    samples.provenance["label"] = {"source": "recorded", "what": "the decisions in the bags "
                                   "(/uav/relay ue, move)"}
    return samples
