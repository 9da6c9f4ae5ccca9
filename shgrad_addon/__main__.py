"""`python -m shgrad_addon ...`: the batch entry points (see cli.py)."""
import sys

from .cli import main

sys.exit(main())
