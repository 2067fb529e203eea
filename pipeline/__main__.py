"""`python -m pipeline` == the `pipeline` console script."""
from .cli import main

main()
