"""The `paper` profile cannot drift from the paper: every setting the paper states, pinned.

Each test names the paper's words it checks (LaTeX in shared/seeds/). Settings the paper leaves
open, and where ours come from, are listed in docs/paper-profile.md."""
from __future__ import annotations

import json

import pytest

from pipeline.config import PROFILES, load_config


@pytest.fixture(scope="module")
def paper():
    return load_config(PROFILES / "paper.yaml").config


def test_table_ii_split_with_fog_and_light_snow_held_out(paper):
    # Appendix, Table "K-RADAR sequence-level split"
    split = paper.ingest.split
    assert split.train == [1, 2, 3, 4, 6, 8, 9, 11, 14, 21, 28, 47]
    assert split.val == [5, 7, 23]
    assert split.test == [18, 38, 42, 46]
    assert paper.ingest.source == "kradar"


def test_input_variants_full_geometry_and_encoder_token_grid(paper):
    # "5-channel [5, 256, 107]", "66-channel [66, 256, 107]"; ResNet-18, layer4 512×8×4,
    # "average pooling with a 4×4 kernel produces 16 tokens of 512 dimensions", "a
    # cross-attention pool variant with 32 learned queries"
    import torch

    from stages.kradar.geometry import geometry
    from stages.kradar.projection import channel_names
    from stages.nn.radar_encoder import RadarEncoder

    geo = geometry(paper.ingest.geometry or "full")
    assert (geo.n_range, geo.n_azimuth) == (256, 107) and geo.shape[0] == 64
    assert paper.project.channels == 5
    assert len(channel_names(5, geo)) == 5 and len(channel_names(66, geo)) == 66
    assert paper.align.pool == "avg" and tuple(paper.teacher.grid) == (4, 4)
    enc = RadarEncoder(5, pool="avg", grid=tuple(paper.teacher.grid)).eval()
    x = torch.zeros(1, 5, geo.n_range, geo.n_azimuth)
    with torch.no_grad():
        fmap = enc.feature_map(x)
        tokens = enc(x)
    assert tuple(fmap.shape[1:]) == (512, 8, 4)
    assert tuple(tokens.shape) == (1, 16, 512)
    # the x-attn column: teacher.grid [8, 4] gives align's pool 32 queries (align.plan)
    xattn = RadarEncoder(66, pool="xattn", grid=(8, 4), n_queries=8 * 4)
    assert xattn.n_tokens == 32


def test_projector_is_the_papers_mlp_with_output_layernorm(paper):
    # "A 2-layer MLP (512 → 2048 → 2048) with GELU", "We apply LayerNorm to the projector output"
    from stages.nn.projector import Projector

    assert paper.vlm.hidden_size == 2048 and paper.align.output_norm == "layernorm"
    proj = Projector(512, paper.vlm.hidden_size, paper.align.output_norm)
    assert sum(p.numel() for p in proj.parameters()) == 5_251_072
    assert type(proj.act).__name__ == "GELU" and type(proj.norm).__name__ == "LayerNorm"


def test_lora_rank_16_on_language_q_k_of_all_36_layers_is_3_7m(paper):
    # "Qwen2.5-VL-3B-Instruct", "Rank-16 LoRA adapters on the Q/K attention projections across
    # all 36 transformer layers (3.7M trainable parameters)"; counted on the meta device
    import re

    import torch
    from transformers import Qwen2_5_VLForConditionalGeneration

    from stages.vlm.configs import qwen25_vl_3b_config
    from stages.vlm.lora import add_lora, trainable_parameters

    assert paper.vlm.path.rstrip("/").endswith("Qwen2.5-VL-3B-Instruct")
    assert paper.finetune.lora_r == 16 and paper.finetune.encoder == "radar"
    with torch.device("meta"):
        model = Qwen2_5_VLForConditionalGeneration(qwen25_vl_3b_config())
    assert model.config.text_config.num_hidden_layers == 36
    peft = add_lora(model, paper.finetune.lora_r, paper.finetune.lora_alpha)
    assert trainable_parameters(peft) == 3_686_400          # "3.7M"
    adapted = {re.sub(r"\.lora_[AB]\..*", "", n) for n, p in peft.named_parameters()
               if p.requires_grad}
    pattern = re.compile(r".*\.language_model\.layers\.(\d+)\.self_attn\.(q_proj|k_proj)$")
    matches = [pattern.match(n) for n in adapted]
    assert all(matches), sorted(n for n, m in zip(adapted, matches) if not m)[:3]
    assert {(int(m[1]), m[2]) for m in matches} == {(i, p) for i in range(36)
                                                   for p in ("q_proj", "k_proj")}


def test_captions_top_4_in_the_radar_fov_and_7_sectors(paper):
    # "filtered to the radar FOV (±53° azimuth, ≤80 m range), sorted by range, and the closest
    # objects" (top-k; Fig. "top-k", Table: k = 4); "one of 7 bearing sectors"
    from stages.captioning import sectors

    c = paper.captions
    assert (c.top_k, c.max_abs_azimuth_deg, c.max_range_m) == (4, 53.0, 80.0)
    assert (paper.align.fov_max_abs_azimuth_deg, paper.align.fov_max_range_m) == (53.0, 80.0)
    assert sectors.N_SECTORS == 7 and sectors.FOV_DEG == 53.0
    assert [sectors.sector_of(a) for a in (53, 0, -53)] == [0, 3, 6]


def test_json_caption_has_the_papers_shape(paper):
    # {"objects":[{"class":"sedan","azimuth_deg":-9,"range_m":13}]}: no "count" field in the
    # paper profile (the demo keeps it, decision 0041)
    from stages.captioning import render

    assert paper.captions.format == "json" and paper.captions.json_count is False
    text = render.json_caption(1, [render.CaptionObject("sedan", 13.2, -9.4)],
                               with_count=paper.captions.json_count)
    assert text == '{"objects":[{"class":"sedan","azimuth_deg":-9,"range_m":13}]}'
    assert list(json.loads(text)) == ["objects"]


def test_stage_1_loss_is_mse_plus_cosine_distance():
    # "to regress frozen SigLIP features ... using MSE plus cosine distance loss"
    import torch

    from stages.align import alignment_loss

    y = torch.randn(2, 16, 8)
    assert float(alignment_loss(y, y)) == pytest.approx(0.0, abs=1e-6)
    assert float(alignment_loss(-y, y)) == pytest.approx(float((4 * y * y).mean()) + 2.0,
                                                         rel=1e-5)
