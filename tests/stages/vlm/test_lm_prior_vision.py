"""`lm_prior` with `vision: true` (decision 0200): the VLM pretraining conditions the LM on the
image in its image slot, and the saved model is a plain local Qwen2.5-VL directory."""
from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def vision_prior(tmp_path_factory):
    from stage2_synth import captions_artifact

    from artifacts.view import Artifact
    from schemas.captions import CaptionsConfig
    from schemas.lm_prior import LmPriorConfig
    from schemas.vlm import VlmConfig
    from stages import lm_prior

    root = tmp_path_factory.mktemp("vlm_prior")
    cap, _ = captions_artifact(root / "captions", 32, 4, "json")
    ingest = Artifact("ingest", "i" * 64, root / "ingest", {"outputs": {"geometry": "demo"}})
    # Few scenes, many steps: the captions can only be told apart through the image.
    cfg = LmPriorConfig(vision=True, steps=150, vocab_size=384, layers=2, batch_size=8, lr=5e-3,
                        corpus_size=8, holdout=0, text_fraction=0.0, image_tokens=4,
                        patch_size=16, vision_width=32, vision_heads=2, workers=1)
    captions = CaptionsConfig()
    outputs = lm_prior.run(cfg, {"captions": cap, "ingest": ingest}, root / "lm_prior",
                           root / "scratch", vlm=VlmConfig(hidden_size=64), captions=captions)
    return root, cfg, captions, outputs


def test_vlm_prior_reads_the_image(vision_prior):
    """After a short training on a few rendered scenes, their captions cost less with their
    own images in the slot than with another scene's image (rolled) or a blank one."""
    import torch

    from stages import lm_prior
    from stages.vlm.loading import load_vlm
    from stages.vlm.vision import image_size

    root, cfg, captions, outputs = vision_prior
    assert outputs["vision"] and outputs["n_scenes"] == 8
    # The real local-directory path that finetune uses.
    model, tok = load_vlm(root / "lm_prior" / "model", root / "lm_prior" / "tokenizer",
                          hidden_size=64)
    images, texts = lm_prior.corpus(cfg, captions, "demo", "json", image_size(model.config))
    assert images.shape[-1] == 64 and len(set(texts)) == 8
    true = lm_prior.image_caption_loss(model, tok, "json", images, texts)
    rolled = lm_prior.image_caption_loss(model, tok, "json", images.roll(1, 0), texts)
    blank = lm_prior.image_caption_loss(model, tok, "json", torch.zeros_like(images), texts)
    assert true < 0.75 * rolled and true < 0.75 * blank, (true, rolled, blank)


def test_image_tokens_fill_the_slot_stage2_uses(vision_prior):
    """As many merged image tokens as `image_tokens`, of the LM's width: the radar tokens'
    shape in Stage 2's image slot."""
    import torch

    from stages.vlm.loading import load_vlm
    from stages.vlm.vision import image_tokens

    root, cfg, *_ = vision_prior
    model, _ = load_vlm(root / "lm_prior" / "model", root / "lm_prior" / "tokenizer")
    tokens = image_tokens(model, torch.randn(3, 3, 64, 64))
    assert tokens.shape == (3, cfg.image_tokens, 64)
    # Each image's tokens depend on that image only.
    again = image_tokens(model, torch.randn(3, 3, 64, 64))
    assert not torch.allclose(tokens[0], again[0])


def test_patchify_keeps_merge_groups_contiguous():
    import torch

    from stages.vlm.vision import MERGE, patchify

    img = torch.arange(3 * 8 * 8, dtype=torch.float32).reshape(1, 3, 8, 8)
    flat, grid = patchify(img, 2)
    assert grid.tolist() == [[1, 4, 4]] and flat.shape == (16, 3 * 2 * 2 * 2)
    # Rows 0..3 are the top-left 2x2 group of patches: pixels (0..3, 0..3) of channel 0.
    top_left = {int(v) for v in flat[:MERGE * MERGE, :4].flatten()}  # channel 0, frame 0
    assert top_left == {int(v) for v in img[0, 0, :4, :4].flatten()}
    with pytest.raises(ValueError, match="do not tile"):
        patchify(torch.zeros(1, 3, 10, 10), 2)


def test_siglip_tower_prior_reads_the_image(tmp_path):
    """`vision_tower: siglip` (decision 0218): the frozen demo SigLIP (here a tiny random one
    saved as siglip_prior's `vision/`) fills the slot through a trained merger; the LM learns to
    read it, and the tower itself is not trained."""
    import torch
    from safetensors.torch import load_file
    from stage2_synth import captions_artifact
    from transformers import SiglipVisionConfig, SiglipVisionModel

    from artifacts.view import Artifact
    from schemas.captions import CaptionsConfig
    from schemas.lm_prior import LmPriorConfig
    from schemas.vlm import VlmConfig
    from stages import lm_prior
    from stages.vlm.loading import load_vlm

    torch.manual_seed(0)
    tower = SiglipVisionModel(SiglipVisionConfig(image_size=32, patch_size=8, hidden_size=32,
                                                 intermediate_size=64, num_hidden_layers=1,
                                                 num_attention_heads=2))
    tower.save_pretrained(str(tmp_path / "siglip" / "vision"))
    before = {k: v.clone() for k, v in tower.state_dict().items()}
    siglip = Artifact("siglip_prior", "s" * 64, tmp_path / "siglip", {"outputs": {}})
    cap, _ = captions_artifact(tmp_path / "captions", 32, 4, "json")
    ingest = Artifact("ingest", "i" * 64, tmp_path / "ingest", {"outputs": {"geometry": "demo"}})
    cfg = LmPriorConfig(vision=True, vision_tower="siglip", steps=150, vocab_size=384, layers=2,
                        batch_size=8, lr=5e-3, corpus_size=8, holdout=0, text_fraction=0.0,
                        image_tokens=4, workers=1)
    captions = CaptionsConfig()
    with pytest.raises(ValueError, match="vision_tower=own"):
        lm_prior.run(cfg, {"captions": cap, "ingest": ingest}, tmp_path / "no", tmp_path / "s",
                     vlm=VlmConfig(hidden_size=64), captions=captions)
    out = lm_prior.run(cfg, {"captions": cap, "ingest": ingest, "siglip_prior": siglip},
                       tmp_path / "lm_prior", tmp_path / "scratch", vlm=VlmConfig(hidden_size=64),
                       captions=captions)
    assert out["vision"] and (tmp_path / "lm_prior" / "merger.safetensors").is_file()
    model, tok = load_vlm(tmp_path / "lm_prior" / "model", tmp_path / "lm_prior" / "tokenizer")
    frozen, merger = lm_prior.siglip_tower({"siglip_prior": siglip}, 64)
    assert all(torch.equal(before[k], v) for k, v in frozen.state_dict().items())
    merger.load_state_dict(load_file(str(tmp_path / "lm_prior" / "merger.safetensors")))
    images, texts = lm_prior.corpus(cfg, captions, "demo", "json", 32)
    tokens = lm_prior.siglip_tokens(frozen, images, 4)
    assert tokens.shape == (8, 4, 32)
    true = lm_prior.image_caption_loss(model, tok, "json", tokens, texts, encode=merger)
    rolled = lm_prior.image_caption_loss(model, tok, "json", tokens.roll(1, 0), texts,
                                         encode=merger)
    assert true < 0.75 * rolled, (true, rolled)
