"""``python -m scan2cage`` runs the command line."""

import sys

from scan2cage.cli import main

sys.exit(main())
