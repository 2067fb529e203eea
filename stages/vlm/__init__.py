"""The frozen language model of Stage 2: Qwen2.5-VL configs, offline loading, the demo tokenizer,
LoRA placement, the prompt / batch layout and greedy decoding. Heavy imports live in functions."""
