"""geoloc.models: the networks (SeqRelocNet and the PoseNet / MapNet baselines).

Conventions:

- Every model takes a clip ``(B, N, 3, H, W)`` of float images, ``H`` and ``W`` multiples of 32
  (else ``ValueError``), and returns a :class:`PoseOutput`: ``global_poses`` SE3 ``(B, N)``
  (camera-to-world) with the raw head output ``global_logq`` ``(B, N, 6) = [t, log q]``, and
  for SeqRelocNet ``relative_poses`` SE3 ``(B, N-1)`` with ``T_{i,i+1} = P_i^-1 P_{i+1}``
  and ``relative_logq``. Poses are made by :func:`geoloc.geometry.logq_to_pose`; no pose
  math is done here.
- ``model(clip, return_attention=True)`` also returns SeqRelocNet's attention weights.
- Trunk weights: ``weights=None`` starts from random (one :class:`RandomInitWarning`),
  ``"imagenet"`` reads torchvision's cached file (never downloads), a path reads that file.

Which to use:

- from a configuration: :func:`build_model` ``(name, backbone=..., width=..., **options)``,
  ``name`` a key of :data:`MODELS`
- the paper's network: :class:`SeqRelocNet`; baselines: :class:`PoseNet`, :class:`MapNet`
- a deployable graph: :func:`export_model`, :func:`save_exported`, :func:`load_exported`,
  :func:`run_exported`
"""

from geoloc.models.attention import ContentAugmentation
from geoloc.models.backbone import RandomInitWarning, ResNetTrunk, build_trunk
from geoloc.models.convlstm import ConvLSTM
from geoloc.models.export import export_model, load_exported, run_exported, save_exported
from geoloc.models.factory import MODELS, build_model
from geoloc.models.output import AttentionWeights, PoseOutput
from geoloc.models.posenet import MapNet, PoseNet
from geoloc.models.seqreloc import SeqRelocNet

__all__ = [
    "MODELS",
    "AttentionWeights",
    "ContentAugmentation",
    "ConvLSTM",
    "MapNet",
    "PoseNet",
    "PoseOutput",
    "RandomInitWarning",
    "ResNetTrunk",
    "SeqRelocNet",
    "build_model",
    "build_trunk",
    "export_model",
    "load_exported",
    "run_exported",
    "save_exported",
]
