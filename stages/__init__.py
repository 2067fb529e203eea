"""One module per pipeline stage; subpackages hold what stages share.

Contract (docs/architecture.md): a stage module is plain functions over
(validated config section, input artifacts, output dir, scratch dir). It never touches the
store; the runner in `pipeline` does.
"""
