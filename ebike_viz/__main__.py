"""``python -m ebike_viz`` is the ``ebike-viz`` command."""

import sys

from ebike_viz.cli import main

sys.exit(main())
