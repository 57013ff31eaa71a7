"""`python -m colloidnav ...` is the `colloidnav` command."""

import sys

from colloidnav.services.cli import main

sys.exit(main())
