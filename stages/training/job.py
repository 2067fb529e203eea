"""A training job as the stages that train (`align`, `detect`) run it: a JSON plan in
`scratch/job.json`, trained in this process or under torchrun, ending in a final checkpoint.

The job (a JSON-able dict with a `scratch` key) is everything a worker needs; its digest (the
job without `scratch`) names it, so a checkpoint written by any other job is never resumed and
never taken for this job's result.
"""
from __future__ import annotations

import hashlib
import json
import sys
from collections.abc import Callable
from pathlib import Path

JOB_FILE = "job.json"


def job_digest(job: dict) -> str:
    """Identity of a training job: a checkpoint from any other job is never resumed."""
    body = {k: v for k, v in job.items() if k != "scratch"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def train_to_final_checkpoint(job: dict, train: Callable[[dict], None], worker: str,
                              nproc: int, stage: str) -> tuple[dict, dict]:
    """Write `scratch/job.json`, train it (`train(job)` here, or `nproc` torchrun processes of
    `python -m <worker> job.json`), and return the (tensors, manifest) of its final checkpoint.

    Raises RuntimeError naming the scratch directory if training ended without a complete
    checkpoint of this very job."""
    from stages.training import ddp
    from stages.training.checkpoint import load_checkpoint, write_json_atomic

    scratch = Path(job["scratch"])
    job_path = scratch / JOB_FILE
    write_json_atomic(job_path, job)
    if nproc > 1:
        ddp.launch(nproc, worker, [str(job_path)])
    else:
        train(job)
    found = load_checkpoint(scratch)
    if not found or not found[1].get("done") or found[1].get("job") != job_digest(job):
        raise RuntimeError(f"{stage}: training ended without a final checkpoint in {scratch} "
                           f"(rerun the stage; it resumes from the last checkpoint)")
    return found


def worker_main(argv: list[str], train: Callable[[dict], None], worker: str) -> None:
    """The torchrun worker entry point: `python -m <worker> JOB.json`."""
    if len(argv) != 1:
        raise SystemExit(f"usage: python -m {worker} JOB.json")
    train(json.loads(Path(argv[0]).read_text()))


def resume(job: dict, model, optimizer, meta: dict, keep: tuple[str, ...], stage: str,
           total: int, is_main: bool) -> tuple[int, dict]:
    """Continue this job from the last checkpoint in its scratch directory, if it wrote one.

    Restores the model and optimizer state (`checkpoint.training_state`), copies the manifest's
    `keep` keys and `resumed_from` into `meta` and notes the step resumed from. Returns (step,
    the checkpoint's tensors, for any extra ones a stage keeps) or (0, {}) for a fresh start."""
    from stages.training.checkpoint import load_checkpoint, restore_training_state

    found = load_checkpoint(Path(job["scratch"]))
    if not found or found[1].get("job") != meta["job"]:
        return 0, {}
    tensors, saved = found
    restore_training_state(model, optimizer, tensors)
    meta.update({k: saved[k] for k in (*keep, "resumed_from")})
    meta["resumed_from"].append(saved["step"])
    if is_main:
        print(f"{stage}: resuming from step {saved['step']} of {total}", file=sys.stderr)
    return saved["step"], tensors


def rank_batches(dataset, seed: int, epoch: int, window: int, batch_size: int,
                 steps_per_epoch: int, skip: int, rank: int, world: int) -> list[list[int]]:
    """This rank's strided share of each global batch of an epoch, the first `skip` batches
    (done before a resume) left out; the order is `data.chunk_shuffled_order`'s."""
    from stages.training.data import chunk_shuffled_order

    order = chunk_shuffled_order(dataset, seed, epoch, window)
    return [order[i * batch_size:(i + 1) * batch_size][rank::world]
            for i in range(skip, steps_per_epoch)]


def step_plan(n_train: int, batch_size: int, epochs: int, warmup_frac: float,
              stage: str) -> tuple[int, int, int]:
    """(steps per epoch, total steps, warm-up steps) of a job; a clear error when the train
    split is smaller than one batch."""
    steps_per_epoch = n_train // batch_size
    if steps_per_epoch == 0:
        raise ValueError(f"{stage}: {n_train} train frames is fewer than one batch "
                         f"({stage}.batch_size {batch_size})")
    total = steps_per_epoch * epochs
    return steps_per_epoch, total, max(1, round(warmup_frac * total))
