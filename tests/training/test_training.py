"""The training loop: outputs, exact resume after SIGKILL, NaN stop, failed writes, early errors."""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
import yaml
from torch import nn

from geoloc.cli import main
from geoloc.runtime import checkpoint as ck
from geoloc.runtime.config import ConfigError, TrainConfig, load_config
from geoloc.runtime.inputs import split_train_val
from geoloc.training import losses
from geoloc.training.distributed import Dist, EpochBatchSampler
from geoloc.training.log import write_run_info
from geoloc.training.loop import NonFiniteLossError, _samples, _validation_due, train
from geoloc.training.rundir import RunDirError
from geoloc.training.schedule import learning_rate
from geoloc.training.state import TrainState
from geoloc.training.step import Learner, train_step
from tests.workflow import REPO, SCENE, train_argv, write_config


def _train(config: Path, root: Path, out: Path, **kw):
    return train(config, dataset="7scenes", root=root, scene=SCENE, out=out, progress=False, **kw)


def test_cosine_schedule_reaches_the_optimizer(scene_root: Path, tmp_path: Path) -> None:
    cfg = write_config(tmp_path / "c.yaml", optim={"schedule": "cosine", "warmup_steps": 2})
    out = tmp_path / "run"
    r = _train(cfg, scene_root, out)
    with (out / "train_log.csv").open() as f:
        rates = [float(x["lr"]) for x in csv.DictReader(f)]
    expected = [learning_rate(r.config.optim, s, r.step) for s in range(r.step)]
    assert rates == pytest.approx(expected) and rates[1] > rates[0] and rates[-1] < rates[2]


def test_run_folder_contents(scene_root: Path, config_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = _train(config_file, scene_root, out)
    assert r.step == 6 and r.best is not None and r.best_checkpoint == out / "best.pt"
    run = json.loads((out / "run.json").read_text())
    assert run["git_revision"] != "" and run["val_sequences"] == ["seq-02"]
    assert run["train_sequences"] == ["seq-01"]
    saved = load_config(out / "config.yaml")
    assert saved.to_dict() == r.config.to_dict()
    with (out / "train_log.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(x["step"]) for x in rows] == [1, 2, 3, 4, 5, 6]
    assert {"loss", "L_g", "L_vo", "L_joint", "frames_per_s", "joint_distance.beta"} <= set(rows[0])
    assert {float(x["lr"]) for x in rows} == {r.config.optim.lr}
    last = ck.load_checkpoint(out / "last.pt")
    assert (last["step"], last["epoch"], last["batch"]) == (6, 1, 0)
    assert TrainState.from_checkpoint(last, out / "last.pt") == TrainState(6, 1, 0, r.best)
    assert set(last["loss"]) == {
        f"{n}_distance.{p}" for n in ("global", "vo", "joint") for p in ("beta", "gamma")
    }
    assert last["stats"]["mean_image"].shape == (3, 48, 64)
    # Computed once per scene: the next run reads them from the scene's cache folder.
    assert list((scene_root / SCENE / ".geoloc_cache").glob("image_stats-*.npz"))
    assert {"state", "param_groups"} <= set(last["optimizer"])
    assert not list(out.glob(".*tmp"))
    # The same seed gives the same run.
    again = _train(config_file, scene_root, tmp_path / "again")
    assert again.final_loss == r.final_loss


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return ck.load_checkpoint(path)["model"]


def test_sigkill_then_resume_equals_uninterrupted(scene_root: Path, tmp_path: Path) -> None:
    cfg = write_config(tmp_path / "c.yaml", train={"max_steps": 9, "checkpoint_every": 2})
    reference = _train(cfg, scene_root, tmp_path / "ref")
    assert reference.step == 9

    out = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "geoloc",
        *train_argv(scene_root, cfg, out),
    ]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    killed_at = None
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if (out / "last.pt").is_file():
                state = ck.load_checkpoint(out / "last.pt")
                if state["step"] >= 2 and state["batch"] != 0:  # mid-epoch
                    os.kill(proc.pid, signal.SIGKILL)
                    killed_at = state["step"]
                    break
            time.sleep(0.01)
    finally:
        if proc.poll() is None and killed_at is None:
            proc.kill()
        proc.wait()
    assert killed_at is not None, f"the run ended before it could be killed: {proc.stderr.read()}"
    assert proc.returncode == -signal.SIGKILL
    assert ck.load_checkpoint(out / "last.pt")["step"] < 9

    rc = main([*cmd[3:], "--resume"])
    assert rc == 0
    resumed, ref = _weights(out / "last.pt"), _weights(tmp_path / "ref" / "last.pt")
    assert ck.load_checkpoint(out / "last.pt")["step"] == 9
    for k in ref:
        assert torch.equal(resumed[k], ref[k]), k
    with (out / "train_log.csv").open() as f:
        steps = [int(r["step"]) for r in csv.DictReader(f)]
    assert steps == list(range(1, 10))  # rows the killed run wrote after its checkpoint are gone


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_nan_loss_stops_without_touching_the_good_checkpoint(
    scene_root: Path, tmp_path: Path, monkeypatch, bad: float
) -> None:
    cfg = write_config(tmp_path / "c.yaml", train={"checkpoint_every": 2, "validate_every": None})
    real = losses.SeqRelocLoss.forward
    calls = {"n": 0}

    def poisoned(self, out, target):
        calls["n"] += 1
        terms = real(self, out, target)
        if calls["n"] >= 5:
            terms.total = terms.total * bad
        return terms

    monkeypatch.setattr(losses.SeqRelocLoss, "forward", poisoned)
    out = tmp_path / "run"
    with pytest.raises(
        NonFiniteLossError, match=rf"step 5: the loss is {bad}.*last good checkpoint: .*last\.pt"
    ):
        _train(cfg, scene_root, out)
    state = ck.load_checkpoint(out / "last.pt")
    assert state["step"] == 4
    assert all(torch.isfinite(v).all() for v in state["model"].values() if v.is_floating_point())


def test_failed_checkpoint_write_keeps_the_last_good_one(
    scene_root: Path, tmp_path: Path, monkeypatch
) -> None:
    cfg = write_config(tmp_path / "c.yaml", train={"checkpoint_every": 2, "validate_every": None})
    real_save = torch.save
    calls = {"n": 0}

    def disk_full(obj, f, *a, **kw):
        calls["n"] += 1
        if calls["n"] == 2:
            f.write(b"PK\x03\x04 half a checkpoint")
            raise OSError(28, "No space left on device")
        return real_save(obj, f, *a, **kw)

    monkeypatch.setattr(ck.torch, "save", disk_full)
    out = tmp_path / "run"
    with pytest.raises(ck.CheckpointError, match=r"last\.pt: No space left on device"):
        _train(cfg, scene_root, out)
    monkeypatch.undo()
    assert ck.load_checkpoint(out / "last.pt")["step"] == 2
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")]


def test_unwritable_run_folder_fails_before_training(
    scene_root: Path, config_file: Path, tmp_path: Path, capsys
) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    with pytest.raises(RunDirError, match="a_file exists and is not a folder"):
        _train(config_file, scene_root, blocker / "run")
    rc = main(train_argv(scene_root, config_file, blocker / "run"))
    assert rc == 1 and "not a folder" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"root": "missing_root"}, r"missing_root"),
        ({"scene": "no_such_scene"}, r"no_such_scene"),
        (
            {"config_text": "train:\n  batch_sise: 2\n"},
            r"bad\.yaml: unknown key 'train\.batch_sise'",
        ),
        ({"config_text": "data:\n  val_sequences: [seq-03]\n"}, r"'seq-03' is a test sequence"),
        ({"config_text": "train:\n  batch_size: 64\n"}, r"train.batch_size: 64 clips per batch"),
        ({"model": "posenet"}, r"model.name is 'lsg' but --model posenet"),
    ],
)
def test_bad_input_fails_before_training(
    scene_root: Path, config_file: Path, tmp_path: Path, capsys, change: dict, message: str
) -> None:
    config = config_file
    if "config_text" in change:
        config = tmp_path / "bad.yaml"
        base = yaml.safe_load(config_file.read_text())
        for section, values in yaml.safe_load(change["config_text"]).items():
            base[section].update(values)
        config.write_text(yaml.safe_dump(base))
    root = tmp_path / change["root"] if "root" in change else scene_root
    out = tmp_path / "run"
    rc = main(
        train_argv(
            root,
            config,
            out,
            scene=change.get("scene", SCENE),
            model=change.get("model", "lsg"),
        )
    )
    err = capsys.readouterr().err
    assert rc == 1 and re.search(message, err), err
    assert not (out / "last.pt").exists()


def test_resume_rules(scene_root: Path, config_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    with pytest.raises(RunDirError, match=r"no last\.pt to resume"):
        _train(config_file, scene_root, out, resume=True)
    _train(config_file, scene_root, out, max_steps=2)
    with pytest.raises(RunDirError, match="already holds a run"):
        _train(config_file, scene_root, out)
    other = write_config(tmp_path / "other.yaml", optim={"lr": 0.5})
    with pytest.raises(ck.CheckpointError, match=r"another config \(optim.lr"):
        _train(other, scene_root, out, resume=True)
    assert _train(config_file, scene_root, out, resume=True, max_steps=3).step == 3
    run = json.loads((out / "run.json").read_text())
    assert run["train_sequences"] == ["seq-01"] and [r["step"] for r in run["resumed"]] == [2]


@pytest.mark.parametrize("model", ["posenet", "mapnet"])
def test_baselines_train(scene_root: Path, tmp_path: Path, model: str) -> None:
    cfg = write_config(
        tmp_path / "c.yaml",
        model={"name": model, "options": {}},
        loss={"beta": 0.0, "gamma": -3.0},
        train={"max_steps": 2},
    )
    r = _train(cfg, scene_root, tmp_path / "run", model=model)
    assert r.step == 2 and torch.isfinite(torch.tensor(r.final_loss))
    assert set(ck.load_checkpoint(r.last_checkpoint)["loss"]) >= {"global_distance.beta"}


def test_batch_order_is_shared_and_sharded() -> None:
    full = list(EpochBatchSampler(10, 4, seed=3, epoch=1))
    flat = [i for b in full for i in b]
    assert len(full) == 2 and len(flat) == len(set(flat)) == 8
    halves = [list(EpochBatchSampler(10, 4, seed=3, epoch=1, rank=r, world_size=2)) for r in (0, 1)]
    assert [a + b for a, b in zip(*halves, strict=True)] == full
    assert list(EpochBatchSampler(10, 4, seed=3, epoch=1, start=1)) == full[1:]
    assert list(EpochBatchSampler(10, 4, seed=3, epoch=2)) != full
    with pytest.raises(ValueError, match="split evenly"):
        EpochBatchSampler(10, 3, seed=0, epoch=0, world_size=2)


def test_config_conflicts() -> None:
    from geoloc.training.loop import resolve_config

    with pytest.raises(ConfigError, match="not both"):
        resolve_config(None, max_steps=2, epochs=1)
    cfg = resolve_config(None, model="mapnet", variant="full", epochs=3)
    assert (cfg.model.name, cfg.train.epochs, cfg.train.max_steps) == ("mapnet", 3, None)


class _FakeScene:
    name = "fake"

    def __init__(self, train: list[str], test: list[str], val: list[str]) -> None:
        self.splits = {
            k: [SimpleNamespace(name=n) for n in v]
            for k, v in (("train", train), ("test", test), ("val", val))
        }

    def sequences(self, split: str) -> list:
        return self.splits[split]

    def has_split(self, split: str) -> bool:
        return bool(self.splits[split])


def _names(seqs: list) -> list[str]:
    return [s.name for s in seqs]


def test_validation_split_choice() -> None:
    paper = load_config()  # data.validation "split": the scene's own split, else none
    tr, va = split_train_val(_FakeScene(["a", "b", "c"], ["t"], []), paper)
    assert (_names(tr), _names(va)) == (["a", "b", "c"], [])  # every training sequence
    tr, va = split_train_val(_FakeScene(["a", "b"], ["t"], ["v"]), paper)
    assert (_names(tr), _names(va)) == (["a", "b"], ["v"])  # the scene's ValSplit
    none = load_config(overrides={"data": {"validation": "none"}})
    tr, va = split_train_val(_FakeScene(["a", "b"], ["t"], ["v"]), none)
    assert (_names(tr), _names(va)) == (["a", "b"], [])
    cfg = load_config(overrides={"data": {"validation": "holdout"}})
    tr, va = split_train_val(_FakeScene(["a", "b", "c"], ["t"], []), cfg)
    assert (_names(tr), _names(va)) == (["a", "b"], ["c"])  # the last training sequence
    tr, va = split_train_val(_FakeScene(["a", "b"], ["t"], ["v"]), cfg)
    assert (_names(tr), _names(va)) == (["a", "b"], ["v"])  # the scene's ValSplit
    with pytest.raises(ConfigError, match="needs two or more training sequences"):
        split_train_val(_FakeScene(["a"], ["t"], []), cfg)
    named = load_config(overrides={"data": {"validation": "holdout", "val_sequences": ["a", "v"]}})
    tr, va = split_train_val(_FakeScene(["a", "b"], ["t"], ["v"]), named)
    assert (_names(tr), _names(va)) == (["b"], ["a", "v"])
    for bad, msg in (
        (["t"], "is a test sequence"),
        (["zz"], "no training or validation"),
        (["a", "b"], "every training sequence"),
    ):
        with pytest.raises(ConfigError, match=msg):
            split_train_val(
                _FakeScene(["a", "b"], ["t"], []),
                load_config(overrides={"data": {"validation": "holdout", "val_sequences": bad}}),
            )
    with pytest.raises(ConfigError, match=r"'data\.val_sequences' must be null unless"):
        load_config(overrides={"data": {"val_sequences": ["a"]}})


def test_saved_configs_of_older_runs_read_as_they_trained() -> None:
    from geoloc.runtime.config import saved_config

    old = load_config().to_dict()
    del old["data"]["validation"], old["train"]["precision"]
    cfg = saved_config(old)
    assert cfg.data.validation == "holdout" and cfg.train.precision == "fp32"


def test_log_truncation_drops_rows_after_the_checkpoint(tmp_path: Path) -> None:
    from geoloc.training.rundir import ScalarLog

    log = ScalarLog(tmp_path / "log.csv")
    for step in (1, 2, 3):
        log.log({"step": step, "loss": 1.0 / step})
    with (tmp_path / "log.csv").open("a") as f:
        f.write("1")  # row "12,0.08" cut short by SIGKILL: it must not pass for step 1
    log.truncate_after(2)
    with (tmp_path / "log.csv").open() as f:
        assert [r["step"] for r in csv.DictReader(f)] == ["1", "2"]


def test_tensorboard_is_used_when_importable(tmp_path: Path, monkeypatch) -> None:
    from geoloc.training.rundir import ScalarLog

    seen = []

    class Writer:
        def __init__(self, logdir: str) -> None:
            seen.append(("dir", logdir))

        def add_scalar(self, tag: str, value: float, step: int) -> None:
            seen.append((tag, value, step))

        def flush(self) -> None: ...

        def close(self) -> None:
            seen.append("closed")

    monkeypatch.setitem(
        sys.modules, "torch.utils.tensorboard", SimpleNamespace(SummaryWriter=Writer)
    )
    log = ScalarLog(tmp_path / "train_log.csv", tmp_path / "tb")
    log.log({"step": 3, "loss": 0.5})
    log.close()
    assert seen == [("dir", str(tmp_path / "tb")), ("train_log/loss", 0.5, 3), "closed"]
    assert (tmp_path / "train_log.csv").read_text().splitlines() == ["step,loss", "3,0.5"]


def test_train_state_round_trips_through_a_checkpoint(tmp_path: Path) -> None:
    best = {"metric": "median_translation_m", "value": 0.25, "step": 6}
    state = TrainState(step=7, epoch=2, batch=1, best=best)
    rest = {"model": {}, "loss": {}, "optimizer": {}, "rng": [], "config": {}}
    path = ck.save_checkpoint(tmp_path / "last.pt", {**state.to_checkpoint(), **rest})
    back = TrainState.from_checkpoint(ck.load_checkpoint(path), path)
    assert back == state and back.last_good == path
    assert back != TrainState(step=7, epoch=2, batch=0, best=best)


@pytest.mark.parametrize(
    ("max_steps", "epochs", "steps_to_done"),
    [(None, 2, 6), (4, 2, 4), (8, 1, 8), (1, 5, 1)],
)
def test_one_stop_condition(max_steps: int | None, epochs: int, steps_to_done: int) -> None:
    t = TrainConfig(max_steps=max_steps, epochs=epochs)
    state, taken = TrainState(), 0
    while not state.done(t):
        state.advance(steps_per_epoch=3)
        taken += 1
    assert taken == steps_to_done
    assert (state.epoch, state.batch) == divmod(steps_to_done, 3)
    assert state.at_epoch_start() == (steps_to_done % 3 == 0)


def test_best_validation_is_the_lowest_and_never_nan() -> None:
    state = TrainState(step=2)
    assert state.record_validation("median_rotation_deg", 5.0)
    state.step = 4
    assert not state.record_validation("median_rotation_deg", 6.0)
    assert not state.record_validation("median_rotation_deg", float("nan"))
    state.step = 6
    assert state.record_validation("median_rotation_deg", 3.0)
    assert state.best == {"metric": "median_rotation_deg", "value": 3.0, "step": 6}


class _ScaledMean(nn.Module):
    """A stand-in for model and loss: the loss is ``w * scale * mean(images)``."""

    def __init__(self, scale: float) -> None:
        super().__init__()
        self.w, self.scale = nn.Parameter(torch.ones(2)), scale

    def forward(self, images: torch.Tensor, poses: torch.Tensor):
        total = (self.w * self.scale * images.mean()).sum()
        return total, {"L_g": total}


def _toy_learner(scale: float) -> Learner:
    net = _ScaledMean(scale)
    optimizer = torch.optim.Adam(net.parameters(), lr=1.0)
    return Learner(net, nn.Module(), optimizer, net, Dist(0, 1, 0, torch.device("cpu")), False)


def test_train_step_updates_at_the_given_rate() -> None:
    learner = _toy_learner(1.0)
    sample = {"images": torch.ones(2, 3, 3, 4, 4), "poses": torch.zeros(2, 3, 7)}
    out = train_step(learner, sample, 0.25, TrainState())
    assert (out.loss, out.lr, out.frames) == (2.0, 0.25, 6)
    assert not out.parts["L_g"].requires_grad
    assert learner.optimizer.param_groups[0]["lr"] == 0.25
    torch.testing.assert_close(learner.net.w.detach(), torch.full((2,), 0.75))  # Adam: lr * sign


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_train_step_with_a_non_finite_loss_changes_nothing(tmp_path: Path, bad: float) -> None:
    learner = _toy_learner(bad)
    sample = {"images": torch.ones(2, 3, 3, 4, 4), "poses": torch.zeros(2, 3, 7)}
    state = TrainState(step=3, last_good=tmp_path / "last.pt")
    with pytest.raises(
        NonFiniteLossError,
        match=rf"^step 4: the loss is {bad} \(L_g={bad}\);.*last good checkpoint: .*last\.pt$",
    ):
        train_step(learner, sample, 0.25, state)
    assert torch.equal(learner.net.w.detach(), torch.ones(2)) and learner.net.w.grad is None
    assert not learner.optimizer.state
    with pytest.raises(NonFiniteLossError, match="no checkpoint was saved"):
        train_step(learner, sample, 0.25, TrainState())


def test_samples_continue_from_mid_epoch_into_the_next_epochs() -> None:
    run = SimpleNamespace(
        cfg=load_config(overrides={"train": {"batch_size": 3, "seed": 5}}),
        dist=Dist(0, 1, 0, torch.device("cpu")),
        data=SimpleNamespace(train=list(range(10))),
    )
    got = [b.tolist() for b, _ in zip(_samples(run, 2, 1), range(6), strict=False)]
    expected = [
        *EpochBatchSampler(10, 3, seed=5, epoch=2, start=1),
        *EpochBatchSampler(10, 3, seed=5, epoch=3),
        *EpochBatchSampler(10, 3, seed=5, epoch=4),
    ][:6]
    assert got == expected and len(got) == 6


@pytest.mark.parametrize(
    ("validate_every", "step", "batch", "done", "due"),
    [
        (None, 5, 0, False, True),  # an epoch ended
        (None, 5, 2, False, False),
        (None, 5, 2, True, True),  # the end of training
        (3, 6, 2, False, True),
        (3, 7, 0, False, False),  # with validate_every, epochs do not count
        (3, 7, 1, True, True),
    ],
)
def test_validation_is_due(
    validate_every: int | None, step: int, batch: int, done: bool, due: bool
) -> None:
    t = TrainConfig(validate_every=validate_every)
    assert _validation_due(t, TrainState(step=step, batch=batch), done) is due


def test_run_info_keeps_the_start_and_appends_each_resume(tmp_path: Path) -> None:
    path = tmp_path / "run.json"
    write_run_info(path, {"scene": "a"}, {"device": "cpu"}, resumed_at=None)
    write_run_info(path, {"scene": "b"}, {"device": "cuda:0"}, resumed_at=4)
    write_run_info(path, {"scene": "c"}, {"device": "cuda:1"}, resumed_at=9)
    assert json.loads(path.read_text()) == {
        "scene": "a",
        "device": "cpu",
        "resumed": [{"step": 4, "device": "cuda:0"}, {"step": 9, "device": "cuda:1"}],
    }
    path.unlink()  # a resume without run.json writes it anew
    write_run_info(path, {"scene": "d"}, {"device": "cpu"}, resumed_at=3)
    assert json.loads(path.read_text()) == {"scene": "d", "device": "cpu"}
