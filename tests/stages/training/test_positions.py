"""Stage 1's optional position loss (decision 0230): each token's target names the object in its
cell, and `align` trains a head on it beside the alignment without changing the default."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from align_fixture import build_fixture
from schemas.align import AlignConfig
from schemas.vlm import VlmConfig
from stages import align
from stages.training.checkpoint import load_align
from stages.training.positions import pooled_index, position_loss, token_targets

DEMO_AXES = (np.arange(64) * 1.85 + 0.9, np.linspace(53, -53, 27))      # 64 x 27 bins


def test_an_object_lands_in_the_token_that_pools_its_cell():
    # stride 8: layer4 is 8 x 4 cells; the 4 x 4 pool takes rows in pairs, columns one each
    assert [pooled_index(i, 8, 4) for i in range(8)] == [0, 0, 1, 1, 2, 2, 3, 3]
    assert [pooled_index(i, 4, 4) for i in range(4)] == [0, 1, 2, 3]
    assert pooled_index(0, 1, 4) == 0                    # a map smaller than the grid
    r, a = DEMO_AXES
    objects = [{"range_m": r[20], "azimuth_deg": a[10]},     # row 20 // 8 = 2 -> 1; col 1
               {"range_m": r[22], "azimuth_deg": a[12]},     # same token, farther
               {"range_m": r[5], "azimuth_deg": a[26]},      # row 0, col 26 // 8 = 3
               {"range_m": 95.0, "azimuth_deg": 0.0}]        # beyond the field of view
    t = token_targets(objects, DEMO_AXES, 8, (4, 4), 80.0, 53.0)
    assert len(t) == 16
    assert t[1 * 4 + 1] == pytest.approx([1.0, a[10] / 53, r[20] / 80])
    assert t[0 * 4 + 3] == pytest.approx([1.0, a[26] / 53, r[5] / 80])
    assert sum(row[0] for row in t) == 2


def test_position_loss_counts_the_place_only_where_an_object_is():
    target = torch.tensor([[[1.0, 0.5, 0.25], [0.0, 0.0, 0.0]]])
    sure = torch.tensor([[[20.0, 0.5, 0.25], [-20.0, 9.0, 9.0]]])   # right; junk where empty
    assert float(position_loss(sure, target)) == pytest.approx(0.0, abs=1e-6)
    off = sure.clone()
    off[0, 0, 1] += 0.3
    assert float(position_loss(off, target)) == pytest.approx(0.3, abs=1e-6)


def test_align_trains_the_position_head_beside_the_alignment(tmp_path):
    # (without the option no `val_position_*` figure appears: test_align_stage.py)
    arts = build_fixture(tmp_path / "fx")
    out, scratch = tmp_path / "out", tmp_path / "scratch"
    out.mkdir()
    scratch.mkdir()
    m = align.run(AlignConfig(epochs=6, batch_size=8, lr=3e-3, position_weight=1.0),
                  arts, out, scratch, vlm=VlmConfig(hidden_size=32))["metrics"]
    encoder, projector, _ = load_align(out)          # the position head is not saved
    assert encoder.n_tokens == 4
    assert 0 <= m["val_position_presence_acc"] <= 1
    # the place of each token's object, better than a constant guess of it
    assert m["val_position_azimuth_mae"] < 0.8 * m["val_position_azimuth_mae_median"]
    assert m["val_position_range_mae"] < 0.8 * m["val_position_range_mae_median"]
    assert m["val_loss_final"] < m["val_loss_initial"]
