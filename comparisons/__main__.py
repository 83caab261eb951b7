"""``python -m comparisons`` is ``fg-rfid bench``."""

import sys

from comparisons.bench import main

sys.exit(main())
