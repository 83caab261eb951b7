"""Real reader logs into recordings: sllurp, Octane CSV, any CSV with a column mapping, plus IMU
logs and handheld command markers (docs/contract.md section 3, ``fg-rfid import``).

Nothing is dropped silently: every data row becomes a message or a rejection with its line and
reason (:class:`ImportReport`). Modules: :mod:`.sllurp`, :mod:`.octane_csv`, :mod:`.csv_reads`
(reader formats), :mod:`.imu`, :mod:`.commands`, :mod:`.timebase` (clock rule), :mod:`.rows`
(field checks), :mod:`.report`, :mod:`.session` (:func:`import_logs`), :mod:`.readers` and
:mod:`.clocks` (several readers' logs: antenna ids, one clock).
"""

from fg_rfid._lazy import lazy_exports

#: Where each public name lives; a submodule is imported when one of its names is first used
#: (``fg_rfid._lazy``: a command loads only what it needs).
_EXPORTS = {
    "csv_reads": ("MappedColumn", "parse_mapping"),
    "report": ("Flag", "ImportReport", "Rejection"),
    "formats": ("READER_FORMATS",),
    "session": ("import_logs",),
    "timebase": ("CLOCK_SET_AFTER_NS",),
}

__all__ = sorted([name for names in _EXPORTS.values() for name in names])
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
