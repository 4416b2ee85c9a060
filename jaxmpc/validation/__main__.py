"""`python -m jaxmpc.validation ARGS` is `jaxmpc validate ARGS` (see `jaxmpc.cli`)."""

import sys

from ..cli import main

sys.exit(main(["validate", *sys.argv[1:]]))
