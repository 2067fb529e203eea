"""Caption rendering, parsing, sectors, metrics, figures (captions and score stages)."""
