"""Fixture stages for the runner's tests: a tiny ingest -> project (partitioned) -> captions ->
score chain with the real stage contract (docs/architecture.md), but no radar and no torch."""
