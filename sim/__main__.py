"""Command line: ``python -m sim run SCENARIO ...`` (a scenario file or a packaged scenario's name), ``python -m sim demo``, ``tune``, ``sweep``, ``beyond``; ``--help`` lists them."""
from .cli import main

raise SystemExit(main())
