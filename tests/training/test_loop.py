"""The shared training loop: a few-step smoke run, resuming, and 2 processes x 2 steps under torchrun (gloo)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import torch

from hdcore.models import build_model
from hdcore.training.loop import TrainConfig, train
from hdcore.training.losses import balanced_bce
from hdcore.training.subspace import default_architecture, subspace_batches, subspace_validator


def _small():
    architecture = {**default_architecture("line", 8), "channels": [8, 8, 8]}
    batches = subspace_batches("line", 8, 1, num_points=1500, num_inliers=300)
    return build_model(architecture), batches, subspace_validator("line", 8, samples=1)


class TestTrain:
    def test_smoke_and_resume(self, tmp_path):
        model, batches, validate = _small()
        history = train(model, batches, validate, TrainConfig(steps=2, steps_per_epoch=1), tmp_path)
        assert [h["step"] for h in history] == [1, 2]
        assert {"precision", "recall", "f1", "ap", "train_loss"} <= set(history[0])
        model2, _, _ = _small()
        resumed = train(model2, batches, validate, TrainConfig(steps=3, steps_per_epoch=1), tmp_path)
        assert [h["step"] for h in resumed] == [1, 2, 3]
        assert resumed[:2] == history
        assert json.loads((tmp_path / "log.json").read_text())[-1]["step"] == 3
        assert torch.load(tmp_path / "state.pt", weights_only=True)["step"] == 3

    def test_loss_decreases_on_a_fixed_batch(self, tmp_path):
        model, batches, _ = _small()
        x, labels = batches(0, 0)
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
        first = None
        for _ in range(15):
            loss = balanced_bce(model(x), labels)
            first = first if first is not None else loss.item()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        assert loss.item() < 0.7 * first


class TestBalancedBCE:
    def test_each_class_weighs_half(self):
        logits = torch.tensor([2.0, -1.0, -1.0, -1.0])
        labels = torch.tensor([1.0, 0.0, 0.0, 0.0])
        bce = torch.nn.functional.binary_cross_entropy_with_logits
        expected = 0.5 * (bce(logits[:1], labels[:1]) + bce(logits[1:], labels[1:]))
        torch.testing.assert_close(balanced_bce(logits, labels), expected)

    def test_single_class(self):
        logits = torch.zeros(3)
        torch.testing.assert_close(balanced_bce(logits, torch.zeros(3)), torch.tensor(0.6931), rtol=1e-3, atol=1e-3)


def test_torchrun_two_processes_gloo(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--standalone",
               "-m", "hdcore.cli", "--threads", "1", "train", "line", "--dim", "8", "--steps", "2",
               "--batch-size", "1", "--steps-per-epoch", "1", "--val-samples", "1", "--train-points", "1500",
               "--out", str(tmp_path / "run"), "--checkpoints", str(tmp_path / "ck")]
    result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    meta = json.loads((tmp_path / "ck" / "line8d.json").read_text())
    assert meta["training"]["world_size"] == 2
    assert len(json.loads((tmp_path / "run" / "log.json").read_text())) == 2
