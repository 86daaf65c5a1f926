"""python -m certify: the same as the certify command."""

import sys

from certify.cli import main

sys.exit(main())
