"""Keys that follow what a stage reads (docs/store.md §1.3, decision 0130), computed statically
for every profile: a test-split edit changes no training key, a train edit does, a sequence's
key does not depend on the other sequences, and K-RADAR data enters by content, not path."""
from __future__ import annotations

import pytest

from artifacts.codehash import CodeHasher
from pipeline.config import load_config
from pipeline.plan import plan
from pipeline.registry import DEFAULT_TABLE, SPLITS

PROFILES = ["test", "demo", "paper"]
TRAINING = {"lm_prior", "siglip_prior", "teacher", "align", "detect", "finetune"}
TEST_SIDE = {"decode", "detect_predict", "score"}


@pytest.fixture(scope="module")
def hasher():
    return CodeHasher(None)


def _plans(hasher, profile, *sets, **extra):
    cfg = load_config(profile, list(sets)).config
    return plan(cfg, DEFAULT_TABLE, hasher, **extra)


def _split(hasher, profile):
    cfg = load_config(profile, []).config
    return {s: list(getattr(cfg.ingest.split, s)) for s in SPLITS}, cfg


def _list(xs):
    return "[" + ",".join(map(str, xs)) + "]"


@pytest.mark.parametrize("profile", PROFILES)
def test_a_new_or_dropped_test_sequence_changes_no_training_key(hasher, profile):
    split, cfg = _split(hasher, profile)
    base = _plans(hasher, profile)
    extra = ([f"simulate.sequences={_list(sorted(set(cfg.simulate.sequences) | {977}))}"]
             if cfg.simulate.sequences is not None else [])
    added = _plans(hasher, profile, f"ingest.split.test={_list(split['test'] + [977])}", *extra)
    dropped = _plans(hasher, profile, f"ingest.split.test={_list(split['test'][:-1])}")
    for other in (added, dropped):
        for stage in TRAINING & set(base):
            assert other[stage].key == base[stage].key, stage
        for stage in TEST_SIDE & set(base):
            assert other[stage].key != base[stage].key, stage
    # the other sequences' per-sequence keys are untouched
    for stage in ("ingest", "project", "captions"):
        for seq in split["test"][:-1]:
            assert added[stage].sequences[seq] == base[stage].sequences[seq]


@pytest.mark.parametrize("profile", PROFILES)
def test_a_train_edit_changes_the_training_keys(hasher, profile):
    split, _ = _split(hasher, profile)
    base = _plans(hasher, profile)
    moved = _plans(hasher, profile, f"ingest.split.train={_list(split['train'][1:])}",
                   f"ingest.split.test={_list(split['test'] + split['train'][:1])}")
    for stage in {"align", "detect", "finetune"} & set(base):
        assert moved[stage].key != base[stage].key, stage
    seq = split["train"][0]
    assert moved["ingest"].sequences[seq] != base["ingest"].sequences[seq]  # its split changed
    assert moved["ingest"].sequences[split["train"][1]] == base["ingest"].sequences[split["train"][1]]


def test_a_simulated_sequence_key_ignores_the_other_sequences_and_the_split(hasher):
    base = _plans(hasher, "test")
    more = _plans(hasher, "test", "simulate.sequences=[1,2,5,18,38,77]",
                  "ingest.split.test=[18]")
    assert more["simulate"].key != base["simulate"].key
    for seq, key in base["simulate"].sequences.items():
        assert more["simulate"].sequences[seq] == key
    assert 77 in more["simulate"].sequences


def test_every_stage_reads_known_splits_and_inputs_it_declares(hasher):
    for profile in PROFILES:
        plans = _plans(hasher, profile)
        for name, p in plans.items():
            assert set(p.spec.reads(load_config(profile, []).config)) <= set(SPLITS), name
            assert set(p.reads) <= set(p.inputs), name
            for i in p.inputs:  # a per-sequence input is read through its sequences only
                assert (i in p.reads) == plans[i].spec.per_sequence, (name, i)


def _tree(root, seqs=(1, 2, 5)):
    for seq in seqs:
        d = root / str(seq)
        for sub in ("info_label", "info_calib", "radar_tesseract", "cam-front"):
            (d / sub).mkdir(parents=True)
        (d / "description.txt").write_text("urban,day,normal")
        (d / "info_label" / "00010_00010.txt").write_text(f"label of {seq}\n")
        (d / "radar_tesseract" / "tesseract_00010.mat").write_bytes(b"m" * 5000)
        (d / "cam-front" / "cam-front_00010.png").write_bytes(b"p" * 100)
    return root


def test_kradar_source_is_keyed_by_content_not_by_mount_point(hasher, tmp_path):
    import shutil

    one = _tree(tmp_path / "a" / "kradar")
    two = tmp_path / "b" / "kradar"
    shutil.copytree(one, two)
    sets = ["ingest.source=kradar", "ingest.split.train=[1]", "ingest.split.val=[2]",
            "ingest.split.test=[5]"]
    cache = tmp_path / "data.json"
    a = _plans(hasher, "test", *sets, f"ingest.roots=[{one}]", data_cache=cache)
    b = _plans(hasher, "test", *sets, f"ingest.roots=[{two}]", data_cache=cache)
    assert a["ingest"].key == b["ingest"].key and a["align"].key == b["align"].key
    assert cache.is_file()
    # an in-place edit of a test label changes ingest, decode and score, not training
    label = one / "5" / "info_label" / "00010_00010.txt"
    label.write_text("label of 5, revised\n")
    c = _plans(hasher, "test", *sets, f"ingest.roots=[{one}]", data_cache=cache)
    assert c["ingest"].key != a["ingest"].key
    assert c["ingest"].sequences[1] == a["ingest"].sequences[1]
    assert c["align"].key == a["align"].key and c["decode"].key != a["decode"].key
    # the key holds a digest of the sequence's file map; the map is there on demand
    assert c["ingest"].seq_recipes[5]["data"] != a["ingest"].seq_recipes[5]["data"]
    assert c["ingest"].seq_recipes[5]["data"].startswith("blake2b:")
    from stages.kradar.identity import map_digest

    files = c["ingest"].data_files([5])[5]           # the map behind the digest, as it is now
    assert map_digest(files) == c["ingest"].seq_recipes[5]["data"]
    assert set(files) == {"description.txt", "info_label/00010_00010.txt",
                          "radar_tesseract/tesseract_00010.mat", "cam-front/cam-front_00010.png"}
    # a tesseract rewritten in place with other bytes at its end changes the key too
    mat = one / "1" / "radar_tesseract" / "tesseract_00010.mat"
    mat.write_bytes(b"m" * 4999 + b"x")
    d = _plans(hasher, "test", *sets, f"ingest.roots=[{one}]", data_cache=cache)
    assert d["ingest"].sequences[1] != c["ingest"].sequences[1]
    assert d["align"].key != c["align"].key


def test_a_no_op_reads_no_per_file_cache_and_still_sees_an_in_place_edit(tmp_path):
    from stages.kradar.identity import map_digest, sequences_digest, sequences_identity

    root = _tree(tmp_path / "kradar")
    cache = tmp_path / "data.json"
    first = sequences_digest([root], [1, 2, 5], cache)
    assert first[1] == map_digest(sequences_identity([root], [1], None)[1])
    assert (tmp_path / "data_sequences.json").is_file()
    cache.write_text("not json")         # a warm no-op must not need the per-file cache
    assert sequences_digest([root], [1, 2, 5], cache) == first
    (root / "2" / "info_label" / "00010_00010.txt").write_text("label of 2, revised, longer\n")
    again = sequences_digest([root], [1, 2, 5], cache)
    assert again[2] != first[2] and again[1] == first[1] and again[5] == first[5]


@pytest.mark.parametrize("profile", ["demo", "paper"])
def test_stage2_on_the_papers_tokens_is_keyed_without_the_head(hasher, profile):
    """Decision 0247: with `finetune.encoder: radar` Stage 2 never imports the detection
    library nor reads detect_predict's settings, so neither enters its key; with the head's
    tokens both do."""
    for encoder, reads_head in (("radar", False), ("radar_detections", True)):
        sets = [f"finetune.encoder={encoder}", "detect.enabled=true"]
        base = _plans(hasher, profile, *sets)
        edited = _plans(hasher, profile, *sets, "detect_predict.nms_m=2.5")
        for stage in ("finetune", "decode"):
            heads = [m for m in base[stage].code_modules if m.startswith("stages.detection")]
            assert bool(heads) == reads_head, (encoder, stage, heads)
        assert ("detect_predict" in base["finetune"].recipe["config"]) == reads_head
        assert (edited["finetune"].key != base["finetune"].key) == reads_head
        assert edited["detect_predict"].key != base["detect_predict"].key
