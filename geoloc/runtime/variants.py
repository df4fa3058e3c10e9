"""The ablation variants of SeqRelocNet and the three parts of the method each one switches on.

A variant is a name in the config (``model.variant``, ``geoloc train --variant``).
:attr:`geoloc.runtime.config.ModelConfig.switches` expands it, in that one place, into a
:class:`Variant`; the network, the loss and evaluation read the switches, never the name, which
stays only where a person reads it (``run.json``, ``metrics.json``, reports). PoseNet and MapNet
have none of the three parts (:data:`BASELINE`) and take ``variant: full`` only.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["BASELINE", "VARIANTS", "Variant"]


@dataclass(frozen=True)
class Variant:
    """What a variant switches on."""

    content_augmentation: bool  # eq. (2) in the network
    joint_loss: bool  # L_joint, eq. (3), in the training loss
    test_time_pgo: bool  # eq. (4) at evaluation, unless pgo.enabled or --pgo / --no-pgo decide


VARIANTS: dict[str, Variant] = {
    "basic": Variant(content_augmentation=False, joint_loss=False, test_time_pgo=False),
    "content": Variant(content_augmentation=True, joint_loss=False, test_time_pgo=False),
    "full": Variant(content_augmentation=True, joint_loss=True, test_time_pgo=True),
}

BASELINE = Variant(content_augmentation=False, joint_loss=False, test_time_pgo=False)
