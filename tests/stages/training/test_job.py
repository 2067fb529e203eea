"""stages.training.job: the job digest and the train-to-final-checkpoint block align and detect
share."""
from __future__ import annotations

import json

import pytest
import torch

from stages.training.checkpoint import save_checkpoint
from stages.training.job import job_digest, train_to_final_checkpoint


def _job(tmp_path, **extra):
    return {"cfg": {"lr": 1e-3}, "ids": ["a", "b"], "scratch": str(tmp_path), **extra}


def test_digest_ignores_scratch_and_sees_everything_else(tmp_path):
    a = _job(tmp_path)
    assert job_digest(a) == job_digest({**a, "scratch": "/elsewhere"})
    assert job_digest(a) != job_digest({**a, "cfg": {"lr": 2e-3}})


def _trainer(done: bool, digest_of=None):
    def train(job):
        meta = {"job": job_digest(digest_of or job), "done": done}
        save_checkpoint(job["scratch"], 3, {"w": torch.ones(2)}, meta)
    return train


def test_returns_the_final_checkpoint_and_writes_the_job(tmp_path):
    job = _job(tmp_path)
    tensors, meta = train_to_final_checkpoint(job, _trainer(True), "stages.x", 1, "x")
    assert torch.equal(tensors["w"], torch.ones(2)) and meta["step"] == 3
    assert json.loads((tmp_path / "job.json").read_text()) == job


@pytest.mark.parametrize("done, other", [(False, False), (True, True)])
def test_an_unfinished_or_foreign_checkpoint_is_refused(tmp_path, done, other):
    job = _job(tmp_path)
    foreign = _job(tmp_path, ids=["c"]) if other else None
    with pytest.raises(RuntimeError, match=r"x: training ended without a final checkpoint"):
        train_to_final_checkpoint(job, _trainer(done, foreign), "stages.x", 1, "x")
