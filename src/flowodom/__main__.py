"""`python -m flowodom` is the `flowodom` command."""

import sys

from .cli import main

sys.exit(main())
