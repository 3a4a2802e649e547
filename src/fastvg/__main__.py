"""`python -m fastvg` runs the command line."""

import sys

from fastvg.cli import main

sys.exit(main())
