"""``python -m fg_rfid`` is ``fg-rfid``."""

import sys

from fg_rfid.cli import main

sys.exit(main())
