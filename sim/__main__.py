"""Command line: ``python -m sim run SCENARIO.json ...`` and ``python -m sim demo --out DIR``."""
from .cli import main

raise SystemExit(main())
