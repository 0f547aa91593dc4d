"""``python -m confaudit`` runs the command line."""

import sys

from confaudit.cli import main

sys.exit(main())
