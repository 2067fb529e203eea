"""The demo tokenizer: byte-level BPE trained locally on train-split captions and prompts, laid
out like Qwen2's (digits split into single tokens, ChatML special tokens, a chat template)."""
from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

# Qwen2.5-VL's special tokens that Stage 2 uses; the radar tokens take the place of image pads.
PAD = "<|endoftext|>"
IM_START, IM_END = "<|im_start|>", "<|im_end|>"
VISION_START, VISION_END, IMAGE_PAD = "<|vision_start|>", "<|vision_end|>", "<|image_pad|>"
SPECIAL_TOKENS = [PAD, IM_START, IM_END, VISION_START, VISION_END, IMAGE_PAD]

# Qwen2's ChatML template, reduced to what Stage 2 uses (string message contents only).
CHAT_TEMPLATE = (
    "{% for message in messages %}"
    "{{ '<|im_start|>' + message['role'] + '\n' + message['content'] + '<|im_end|>' + '\n' }}"
    "{% endfor %}"
    "{% if add_generation_prompt %}{{ '<|im_start|>assistant\n' }}{% endif %}"
)


def train_tokenizer(texts: Iterable[str], out_dir: Path, vocab_size: int = 1024):
    """Train a byte-level BPE on `texts`, save it as a HF tokenizer directory, return it."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.BPE())
    # Qwen2's pre-tokenizer regex matches \p{N} one digit at a time; Digits(individual) does the
    # same, so "13" is always "1" "3" and range/azimuth values are learnt digit by digit.
    tok.pre_tokenizer = pre_tokenizers.Sequence([
        pre_tokenizers.Digits(individual_digits=True),
        pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=True),
    ])
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(vocab_size=vocab_size, special_tokens=SPECIAL_TOKENS,
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
                                  show_progress=False)
    tok.train_from_iterator(texts, trainer=trainer)
    hf = PreTrainedTokenizerFast(tokenizer_object=tok, eos_token=IM_END, pad_token=PAD,
                                 additional_special_tokens=SPECIAL_TOKENS[1:],
                                 padding_side="left", chat_template=CHAT_TEMPLATE)
    out_dir.mkdir(parents=True, exist_ok=True)
    hf.save_pretrained(str(out_dir))
    return hf


def special_ids(tokenizer) -> dict[str, int]:
    """Ids of the special tokens Stage 2 needs, failing clearly if the tokenizer lacks one."""
    ids = {}
    for name, token in (("pad", PAD), ("eos", IM_END), ("bos", PAD), ("image", IMAGE_PAD),
                        ("video", IMAGE_PAD), ("vision_start", VISION_START),
                        ("vision_end", VISION_END)):
        tid = tokenizer.convert_tokens_to_ids(token)
        if tid is None or tid == tokenizer.unk_token_id:
            raise ValueError(f"tokenizer has no special token {token!r}")
        ids[name] = int(tid)
    return ids
