"""``python -m experiments.benchmark``: run the benchmark (see :mod:`experiments.benchmark`)."""
import sys

from .cli import main

sys.exit(main())
