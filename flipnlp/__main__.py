"""``python -m flipnlp`` works like the ``flipnlp`` command."""

import sys

from flipnlp.cli.main import main

sys.exit(main())
