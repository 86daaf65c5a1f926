"""python -m certify: the same as the certify command."""

import sys

from certify.cli.main import main

sys.exit(main())
