"""Pydantic v2 models: one config section and one output manifest per stage.

This package imports nothing else of the project (design.md §2): it is the vocabulary the
store, the stages and the CLI share.
"""
