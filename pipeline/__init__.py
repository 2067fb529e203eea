"""Orchestration: stage registry and DAG, config loading and overrides, runner, CLI."""
