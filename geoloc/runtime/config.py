"""Run configuration: typed sections, read from YAML, validated before anything runs.

A config file is a YAML mapping of sections (``model``, ``data``, ``loss``, ``optim``,
``train``, ``pgo``, ``eval``) whose keys override the defaults below, which are the paper's
(Adam, lr 1e-4, weight decay 5e-4, batch 16 clips of 7 frames, 200 epochs, shorter side 256,
beta/gamma initialised to -3 and 0). A key that is not known, a value of the wrong type or out of
range raises :class:`ConfigError` naming the file and the dotted key; so does a key given twice
in one mapping, at any depth (naming both lines: PyYAML alone would keep the last silently), and
a file that is not UTF-8 (naming the byte). docs/training.md lists every key. The resolved config (defaults plus file plus command line) is saved in each run folder as
``config.yaml`` (its first line, a comment, names the run: ``# geoloc run_id: ID``, see
:mod:`geoloc.training.rundir`) and inside every checkpoint. ``model.variant`` names an ablation variant;
:attr:`ModelConfig.switches` expands it into what it switches (:mod:`geoloc.runtime.variants`).

Which function to use: :func:`load_config` (file or ``None`` for defaults, plus overrides as a
nested dict), :meth:`Config.to_dict` / :func:`config_from_dict`, :func:`dump_config`;
:func:`config_run_id` reads the run id back.
"""

from __future__ import annotations

import dataclasses
import os
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from geoloc.io import FormatError, read_text_utf8, write_text
from geoloc.runtime.variants import BASELINE, VARIANTS, Variant

__all__ = [
    "MODEL_NAMES",
    "Config",
    "ConfigError",
    "DataConfig",
    "EvalConfig",
    "LossConfig",
    "ModelConfig",
    "NovelViewsConfig",
    "OptimConfig",
    "PGOConfig",
    "TrainConfig",
    "config_from_dict",
    "config_run_id",
    "dump_config",
    "load_config",
    "merge_overrides",
    "saved_config",
]

ModelName = Literal["posenet", "mapnet", "lsg"]
# The names the model registry (geoloc.models.MODELS) builds; kept here too so that reading
# a config, or the command line's choices, does not import the networks (torchvision).
MODEL_NAMES: tuple[str, ...] = typing.get_args(ModelName)

BEST_METRICS = (
    "median_translation_m",
    "median_rotation_deg",
    "mean_translation_m",
    "mean_rotation_deg",
)


class ConfigError(ValueError):
    """A config file or override that is not valid; the message names the file and the key."""


@dataclass
class ModelConfig:
    name: ModelName = "lsg"
    variant: str = "full"  # a name of geoloc.runtime.variants.VARIANTS
    backbone: str = "resnet34"
    width: float = 1.0
    weights: str | None = None
    freeze_bn: bool = False
    # Per-frame log-scales (s_t, s_r) from the pose heads, trained with the per-sample form of
    # D (docs/model.md, "Per-frame uncertainty"); off keeps the paper's models as published.
    uncertainty: bool = False
    options: dict[str, Any] = field(default_factory=dict)

    @property
    def switches(self) -> Variant:
        """What ``variant`` switches on for this model; the baselines have none of the parts."""
        return VARIANTS[self.variant] if self.name == "lsg" else BASELINE


@dataclass
class NovelViewsConfig:
    """Training clips replaced by views rendered from depth (:mod:`geoloc.data.novelviews`)."""

    probability: float = 0.0  # 0: off
    max_translation_m: float = 0.1
    max_rotation_deg: float = 5.0
    min_valid_fraction: float = 0.7  # of every frame's pixels; fewer: the offset is redrawn


@dataclass
class DataConfig:
    steps: int = 7
    skip: int = 1
    random_skip: bool = False
    shorter_side: int = 256
    normalization: Literal["mean_image", "channel", "none"] = "mean_image"
    crop: Literal["center", "random"] = "center"
    color_jitter: list[float] | None = None
    # "split": the scene's own validation split (ValSplit.txt) when it has one, else none, so
    # every training sequence is trained on (the paper's protocol); "holdout": validate on
    # val_sequences, held out of training (null: the scene's own validation split, else the
    # last training sequence); "none": never validate.
    validation: Literal["split", "holdout", "none"] = "split"
    val_sequences: list[str] | None = None
    # Frames resized once by `geoloc prepare` (geoloc.data.framecache): "auto" reads them when
    # the cache is there and current, "require" fails without it, "off" always decodes images.
    frame_cache: Literal["auto", "require", "off"] = "auto"
    # Without the frame cache, decode and resize the training and validation frames once and
    # hold them in memory (float32, geoloc.data.memframes) when they take at most this many
    # MiB; 0: decode every clip's frames when it is read. The numbers trained on are the same.
    preload_mib: int = 1024
    num_workers: int = 0
    scene_options: dict[str, Any] = field(default_factory=dict)
    novel_views: NovelViewsConfig = field(default_factory=NovelViewsConfig)


@dataclass
class LossConfig:
    beta: float = -3.0
    gamma: float = 0.0
    learnable: bool = True
    # Initial beta/gamma of L_joint (eq. 3) alone; null: beta/gamma, as the paper.
    joint_beta: float | None = None
    joint_gamma: float | None = None


@dataclass
class OptimConfig:
    lr: float = 1e-4
    weight_decay: float = 5e-4
    # "constant": the paper's fixed learning rate; "cosine": lr * (1 + cos(pi s / S)) / 2 at
    # step s of S, after a linear warm-up of ``warmup_steps`` (short budgets end sharper).
    schedule: Literal["constant", "cosine"] = "constant"
    warmup_steps: int = 0


@dataclass
class TrainConfig:
    batch_size: int = 16
    epochs: int = 200
    max_steps: int | None = None
    seed: int = 0
    checkpoint_every: int = 500
    validate_every: int | None = None
    best_metric: Literal[
        "median_translation_m", "median_rotation_deg", "mean_translation_m", "mean_rotation_deg"
    ] = "median_translation_m"
    log_every: int = 10
    device: str = "auto"
    sync_bn: bool = True
    # Mixed precision of the forward pass (autocast; fp16 with a gradient scaler). The pose
    # heads, the losses and the pose graph stay in float32/float64.
    precision: Literal["fp32", "bf16", "fp16"] = "fp32"
    compile: bool = False  # torch.compile the network and loss


@dataclass
class PGOConfig:
    enabled: bool | None = None
    alpha: float = 1.0
    model: Literal["paper", "se3"] = "paper"
    prior_weights: list[float] | None = None
    edge_weights: list[float] | None = None
    # A model.uncertainty model's eq. (4) weights: each frame's prior and each VO edge by its
    # own predicted scales (null: on for such models; false: one pair from their mean).
    per_frame_weights: bool | None = None
    max_iterations: int = 50
    tol: float | None = None
    robust: Literal["huber", "cauchy"] | None = None
    robust_scale: float | None = None
    scope: Literal["clip", "sequence"] = "clip"


@dataclass
class EvalConfig:
    batch_size: int = 8
    attention_frames: int = 4


@dataclass
class Config:
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    pgo: PGOConfig = field(default_factory=PGOConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (YAML- and checkpoint-safe)."""
        return dataclasses.asdict(self)


def _type_ok(value: Any, tp: Any) -> bool:
    origin = typing.get_origin(tp)
    if tp is Any:
        return True
    if origin in (typing.Union, types.UnionType):
        return any(_type_ok(value, a) for a in typing.get_args(tp))
    if origin is Literal:
        return value in typing.get_args(tp)
    if tp is type(None):
        return value is None
    if tp is bool:
        return isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if tp is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if tp is str:
        return isinstance(value, str)
    if origin is list:
        (item,) = typing.get_args(tp)
        return isinstance(value, list) and all(_type_ok(v, item) for v in value)
    if origin is dict:
        return isinstance(value, dict) and all(isinstance(k, str) for k in value)
    raise TypeError(f"config schema: unsupported type {tp!r}")


def _coerce(value: Any, tp: Any) -> Any:
    """YAML ``1`` where a float is expected becomes ``1.0`` (also inside lists)."""
    options = (
        typing.get_args(tp) if typing.get_origin(tp) in (typing.Union, types.UnionType) else (tp,)
    )
    if isinstance(value, int) and not isinstance(value, bool) and float in options:
        return float(value)
    if isinstance(value, list) and list[float] in options:
        return [float(v) for v in value]
    return value


def _describe(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in typing.get_args(tp))
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if tp is type(None):
        return "null"
    return getattr(tp, "__name__", str(tp)).replace("list", "a list")


def _build(cls: type, data: Any, prefix: str, source: str) -> Any:
    if not isinstance(data, dict):
        where = f"section {prefix!r}" if prefix else "the top level"
        raise ConfigError(f"{source}: {where} must be a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for key in data:
        if key not in names:
            dotted = f"{prefix}.{key}" if prefix else str(key)
            raise ConfigError(
                f"{source}: unknown key {dotted!r} (known keys"
                f"{' in ' + repr(prefix) if prefix else ''}: {', '.join(names)})"
            )
    kwargs = {}
    for name in names:
        if name not in data:
            continue
        dotted = f"{prefix}.{name}" if prefix else name
        tp, value = hints[name], data[name]
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            kwargs[name] = _build(tp, value, dotted, source)
            continue
        if not _type_ok(value, tp):
            raise ConfigError(f"{source}: {dotted!r} must be {_describe(tp)}, got {value!r}")
        kwargs[name] = _coerce(value, tp)
    return cls(**kwargs)


def _check_ranges(cfg: Config, source: str) -> None:
    def need(cond: bool, key: str, what: str, value: Any) -> None:
        if not cond:
            raise ConfigError(f"{source}: {key!r} must be {what}, got {value!r}")

    d, t, o, p, m = cfg.data, cfg.train, cfg.optim, cfg.pgo, cfg.model
    need(
        m.variant in VARIANTS,
        "model.variant",
        f"one of {', '.join(map(repr, VARIANTS))}",
        m.variant,
    )
    need(
        m.name == "lsg" or m.variant == "full",
        "model.variant",
        f"'full' for {m.name} (only lsg has ablation variants)",
        m.variant,
    )
    need(
        "content_augmentation" not in m.options,
        "model.options",
        "without content_augmentation (model.variant switches it)",
        m.options,
    )
    need(
        "uncertainty" not in m.options,
        "model.options",
        "without uncertainty (model.uncertainty switches it)",
        m.options,
    )
    need(m.width > 0, "model.width", "> 0", m.width)
    need(d.steps >= 2 or m.name == "posenet", "data.steps", ">= 2 for sequence models", d.steps)
    need(d.steps >= 1, "data.steps", ">= 1", d.steps)
    need(d.skip >= 1, "data.skip", ">= 1", d.skip)
    need(d.shorter_side >= 32, "data.shorter_side", ">= 32", d.shorter_side)
    need(
        d.color_jitter is None or (len(d.color_jitter) == 4 and min(d.color_jitter) >= 0),
        "data.color_jitter",
        "null or [brightness, contrast, saturation, hue] >= 0",
        d.color_jitter,
    )
    need(
        d.val_sequences is None or d.validation == "holdout",
        "data.val_sequences",
        "null unless data.validation is 'holdout' (the sequences it holds out)",
        d.val_sequences,
    )
    need(d.num_workers >= 0, "data.num_workers", ">= 0", d.num_workers)
    need(d.preload_mib >= 0, "data.preload_mib", ">= 0", d.preload_mib)
    nv = d.novel_views
    need(0 <= nv.probability <= 1, "data.novel_views.probability", "in [0, 1]", nv.probability)
    need(
        nv.max_translation_m >= 0,
        "data.novel_views.max_translation_m",
        ">= 0",
        nv.max_translation_m,
    )
    need(
        0 <= nv.max_rotation_deg <= 180,
        "data.novel_views.max_rotation_deg",
        "in [0, 180]",
        nv.max_rotation_deg,
    )
    need(
        0 <= nv.min_valid_fraction < 1,
        "data.novel_views.min_valid_fraction",
        "in [0, 1)",
        nv.min_valid_fraction,
    )
    need(o.lr > 0, "optim.lr", "> 0", o.lr)
    need(o.weight_decay >= 0, "optim.weight_decay", ">= 0", o.weight_decay)
    need(o.warmup_steps >= 0, "optim.warmup_steps", ">= 0", o.warmup_steps)
    need(t.batch_size >= 1, "train.batch_size", ">= 1", t.batch_size)
    need(t.epochs >= 1, "train.epochs", ">= 1", t.epochs)
    need(t.max_steps is None or t.max_steps >= 1, "train.max_steps", ">= 1 or null", t.max_steps)
    need(t.checkpoint_every >= 1, "train.checkpoint_every", ">= 1", t.checkpoint_every)
    need(
        t.validate_every is None or t.validate_every >= 1,
        "train.validate_every",
        ">= 1 or null",
        t.validate_every,
    )
    need(t.log_every >= 1, "train.log_every", ">= 1", t.log_every)
    need(p.alpha >= 0, "pgo.alpha", ">= 0", p.alpha)
    for key in ("prior_weights", "edge_weights"):
        w = getattr(p, key)
        need(
            w is None or (len(w) == 2 and all(v > 0 for v in w)),
            f"pgo.{key}",
            "null (learnt) or [w_t, w_r] > 0",
            w,
        )
    need(
        not p.per_frame_weights or m.uncertainty,
        "pgo.per_frame_weights",
        "false or null without model.uncertainty (no predicted scales to weigh by)",
        p.per_frame_weights,
    )
    need(p.max_iterations >= 1, "pgo.max_iterations", ">= 1", p.max_iterations)
    need(
        (p.robust is None) == (p.robust_scale is None),
        "pgo.robust_scale",
        "given exactly when pgo.robust is (huber or cauchy)",
        p.robust_scale,
    )
    need(
        p.robust_scale is None or 0 < p.robust_scale < float("inf"),
        "pgo.robust_scale",
        "finite and > 0",
        p.robust_scale,
    )
    need(cfg.eval.batch_size >= 1, "eval.batch_size", ">= 1", cfg.eval.batch_size)


def _merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in override.items():
        if (
            isinstance(v, dict)
            and isinstance(out.get(k), dict)
            and k not in ("options", "scene_options")
        ):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def merge_overrides(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """``override``'s keys over ``base``'s, section by section (``options`` replaced whole)."""
    return _merge(base, override)


class _DuplicateKey(Exception):
    def __init__(self, key: str, first: int, second: int) -> None:
        super().__init__(key)
        self.key, self.first, self.second = key, first, second


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's safe loader, refusing a key that appears twice in one mapping at any depth."""

    def construct_document(self, node: yaml.Node) -> Any:
        _check_unique_keys(node, "", set())
        return super().construct_document(node)


def _check_unique_keys(node: yaml.Node, prefix: str, seen_nodes: set[int]) -> None:
    if id(node) in seen_nodes:  # an alias to a node already checked (or a recursive one)
        return
    seen_nodes.add(id(node))
    if isinstance(node, yaml.MappingNode):
        lines: dict[tuple[str, str], int] = {}
        for key, value in node.value:
            if key.tag == "tag:yaml.org,2002:merge":  # "<<: *base" may override on purpose
                _check_unique_keys(value, prefix, seen_nodes)
                continue
            name = str(key.value) if isinstance(key, yaml.ScalarNode) else "<complex key>"
            dotted = f"{prefix}.{name}" if prefix else name
            line = key.start_mark.line + 1
            if (key.tag, name) in lines:
                raise _DuplicateKey(dotted, lines[(key.tag, name)], line)
            lines[(key.tag, name)] = line
            _check_unique_keys(value, dotted, seen_nodes)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _check_unique_keys(item, f"{prefix}[{i}]", seen_nodes)


def _read_yaml(path: Path) -> Any:
    """The YAML document in ``path``; :class:`ConfigError` naming the file for anything wrong."""
    try:
        text = read_text_utf8(path)
    except FormatError as err:
        raise ConfigError(str(err)) from None
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # a SafeLoader: plain data only
    except _DuplicateKey as err:
        raise ConfigError(
            f"{path}: duplicate key {err.key!r} (lines {err.first} and {err.second}); each "
            "setting may be given once"
        ) from None
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from None


def config_from_dict(data: dict[str, Any], source: str = "config") -> Config:
    """A validated :class:`Config` from a (partial) nested dict; ``source`` names it in errors."""
    cfg = _build(Config, data, "", source)
    _check_ranges(cfg, source)
    return cfg


# Keys that configs saved in checkpoints before the key existed must read as another value than
# today's default, because that value is what those runs did.
_SAVED_BEFORE_KEY: dict[tuple[str, str], Any] = {("data", "validation"): "holdout"}

# Keys that configs saved in checkpoints may hold but geoloc no longer has, with the one value
# whose behaviour remains (the switches measured worse than the paper's and were removed).
_REMOVED_KEYS: dict[tuple[str, str], Any] = {
    ("loss", "absolute_rotation"): "logq",
    ("loss", "joint_rotation"): "logq",
}


def saved_config(data: dict[str, Any], source: str = "checkpoint") -> Config:
    """The :class:`Config` of a run from its saved dict (a checkpoint's ``config`` entry).

    A key added since the run was saved reads as the default, except where that would change
    what the run did (``data.validation``: such runs held a sequence out, ``"holdout"``). A
    removed key is dropped when it holds the behaviour that remains, and refused otherwise.
    """
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for (section, key), value in _SAVED_BEFORE_KEY.items():
        if isinstance(data.get(section), dict):
            data[section].setdefault(key, value)
    for (section, key), kept in _REMOVED_KEYS.items():
        saved = data.get(section)
        if not isinstance(saved, dict) or key not in saved:
            continue
        if saved[key] != kept:
            raise ConfigError(
                f"{source}: the run was trained with {section}.{key}={saved[key]!r}, which "
                f"this version of geoloc no longer has (only {kept!r}, the paper's, remains)"
            )
        del saved[key]
    return config_from_dict(data, source)


def load_config(
    path: str | os.PathLike | None = None, overrides: dict[str, Any] | None = None
) -> Config:
    """Defaults, then the YAML file at ``path`` (if any), then ``overrides``; all validated."""
    data: dict[str, Any] = {}
    source = "defaults"
    if path is not None:
        path = Path(path)
        source = str(path)
        if not path.is_file():
            raise FileNotFoundError(f"config file {path}: no such file")
        loaded = _read_yaml(path)
        data = {} if loaded is None else loaded
        if not isinstance(data, dict):
            raise ConfigError(f"{path}: expected a mapping of sections, got {type(data).__name__}")
        config_from_dict(data, source)  # name the file when the file itself is at fault
    if overrides:
        data = _merge(data, overrides)
        source = f"{source} with command-line overrides"
    return config_from_dict(data, source)


_RUN_ID_LINE = re.compile(r"^# geoloc run_id: (\S+)$")


def dump_config(cfg: Config, path: str | os.PathLike, *, run_id: str | None = None) -> Path:
    """Write the resolved config as YAML (atomically), headed by ``# geoloc run_id: ID`` when a
    run id is given."""
    header = f"# geoloc run_id: {run_id}\n" if run_id else ""
    return write_text(path, header + yaml.safe_dump(cfg.to_dict(), sort_keys=False))


def config_run_id(path: str | os.PathLike) -> str | None:
    """The run id :func:`dump_config` wrote at the top of ``path``, or ``None``."""
    with Path(path).open(encoding="utf-8", errors="replace") as f:
        m = _RUN_ID_LINE.match(f.readline().rstrip("\n"))
    return m.group(1) if m else None
