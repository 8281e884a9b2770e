"""Training smoke tests (2 steps, resume) and checkpoint validation."""

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from dualmanip.geometric.checkpoint import CheckpointError, load_checkpoint
from dualmanip.geometric.network import NetConfig
from dualmanip.geometric.training.dataset import DatasetConfig
from dualmanip.geometric.training.samples import SampleConfig
from dualmanip.geometric.training.train import TrainConfig, train

TINY = TrainConfig(
    steps=2,
    batch_pairs=1,
    save_every=1,
    threads=1,
    dataset=DatasetConfig(frames=4, frames_per_layout=4),
    samples=SampleConfig(n_points=128, n_template=128),
    net=NetConfig(width=16, feature_dim=16, knn=8, train_iterations=4, train_grad_iterations=2),
)


@pytest.fixture(scope="module")
def data_root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("data")


class _Stop(Exception):
    pass


def test_two_steps_then_resume_equals_an_uninterrupted_run(tmp_path, data_root):
    straight = train("block-placement", tmp_path / "a.pt", TINY, data_root=data_root)
    assert straight.step == 2

    def stop_after_first(step, metrics):
        if step == 1:
            raise _Stop

    with pytest.raises(_Stop):
        train("block-placement", tmp_path / "b.pt", TINY, data_root=data_root, on_step=stop_after_first)
    assert load_checkpoint(tmp_path / "b.pt").step == 1
    resumed = train("block-placement", tmp_path / "b.pt", TINY, data_root=data_root)
    assert resumed.step == 2
    for (k, a), (_, b) in zip(straight.net.state_dict().items(), resumed.net.state_dict().items(), strict=True):
        torch.testing.assert_close(a, b, msg=k)
    assert resumed.train_config["steps"] == 2 and "pair" in resumed.loss_weights
    assert all(v == v for v in resumed.metrics.values())  # no NaN


def test_resuming_with_another_config_is_refused(tmp_path, data_root):
    train("block-placement", tmp_path / "c.pt", TINY, data_root=data_root)
    from dualmanip.errors import ConfigError

    with pytest.raises(ConfigError, match="another config"):
        train("block-placement", tmp_path / "c.pt", replace(TINY, steps=3), data_root=data_root)
    with pytest.raises(ConfigError, match="another config"):  # e.g. resumed with --normals
        train(
            "block-placement",
            tmp_path / "c.pt",
            replace(TINY, net=replace(TINY.net, normals=True)),
            data_root=data_root,
        )


def test_corrupt_truncated_and_mismatched_checkpoints_are_refused(tmp_path, data_root):
    good = tmp_path / "g.pt"
    train("block-placement", good, TINY, data_root=data_root)
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(bad)
    trunc = tmp_path / "trunc.pt"
    trunc.write_bytes(good.read_bytes()[:2000])
    with pytest.raises(CheckpointError):
        load_checkpoint(trunc)
    with pytest.raises(CheckpointError, match="is for 'block fish'"):
        load_checkpoint(good, expect_object="soft snake")
    payload = torch.load(good, weights_only=True)
    payload["net_config"]["width"] = 99
    wrong = tmp_path / "wrong.pt"
    torch.save(payload, wrong)
    with pytest.raises(CheckpointError, match="does not match"):
        load_checkpoint(wrong)
    payload = torch.load(good, weights_only=True)
    payload["format"] = "something-else"
    other = tmp_path / "other.pt"
    torch.save(payload, other)
    with pytest.raises(CheckpointError, match="not a"):
        load_checkpoint(other)


def test_a_network_with_normals_trains_and_reloads(tmp_path, data_root):
    cfg = replace(TINY, net=replace(TINY.net, normals=True))
    ck = train("block-placement", tmp_path / "n.pt", cfg, data_root=data_root)
    assert ck.step == 2 and all(v == v for v in ck.metrics.values())
    loaded = load_checkpoint(tmp_path / "n.pt")
    assert loaded.net.cfg.normals and loaded.net.encoder.stem[0].in_features == 6
    # Its weights do not load into a network without normals: the mismatch is named, not a crash.
    payload = torch.load(tmp_path / "n.pt", weights_only=True)
    payload["net_config"]["normals"] = False
    torch.save(payload, tmp_path / "m.pt")
    with pytest.raises(CheckpointError, match="does not match"):
        load_checkpoint(tmp_path / "m.pt")
