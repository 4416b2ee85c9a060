"""`python -m jaxmpc.validation`: the tube validation's command line."""

import sys

from .run import main

sys.exit(main())
