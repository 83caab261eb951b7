"""Real reader logs into recordings: sllurp, Octane CSV, any CSV with a column mapping, plus IMU
logs and handheld command markers (docs/contract.md section 3, ``fg-rfid import``).

Nothing is dropped silently: every data row becomes a message or a rejection with its line and
reason (:class:`ImportReport`). Modules: :mod:`.sllurp`, :mod:`.octane_csv`, :mod:`.csv_reads`
(reader formats), :mod:`.imu`, :mod:`.commands`, :mod:`.timebase` (clock rule), :mod:`.rows`
(field checks), :mod:`.report`, :mod:`.session` (:func:`import_logs`).
"""

from fg_rfid.importers.csv_reads import MappedColumn, parse_mapping
from fg_rfid.importers.report import Flag, ImportReport, Rejection
from fg_rfid.importers.session import READER_FORMATS, import_logs
from fg_rfid.importers.timebase import CLOCK_SET_AFTER_NS

__all__ = [
    "CLOCK_SET_AFTER_NS",
    "READER_FORMATS",
    "Flag",
    "ImportReport",
    "MappedColumn",
    "Rejection",
    "import_logs",
    "parse_mapping",
]
