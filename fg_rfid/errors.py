"""Typed exceptions of fg_rfid.

Every error a user can cause (a bad file, a bad option, an impossible geometry) is one of
these, with a message that says what is wrong and what to do. The command line prints the
message on one line and exits non-zero; it never shows a traceback for them.
"""


class FgRfidError(Exception):
    """Base class of every error fg_rfid raises on purpose."""


class RecordingError(FgRfidError):
    """A recording cannot be read or does not satisfy the contract (docs/contract.md section 2)."""


class GeometryError(FgRfidError):
    """An antenna geometry or a trained model does not fit what it is applied to."""


class SessionError(FgRfidError):
    """A handheld session cannot be split into usable SCAN / TURN / MOVE segments."""


class EstimationError(FgRfidError):
    """An estimator got input it cannot work with (too few reads, no convergence)."""


class ImportFormatError(FgRfidError):
    """A reader, IMU or command log cannot be imported."""


class UnknownReaderError(ImportFormatError):
    """An import names a reader (``--readers``) the setup's ``antennas`` do not, or the inputs
    cannot be told apart by reader."""


class ClockAlignmentError(ImportFormatError):
    """Several readers' logs cannot be put on one clock: no host timestamps, and no reference
    tag both readers read with a pattern to line them up by."""


class ModelFileError(GeometryError):
    """A hyperbola model file is missing, truncated, altered or not a hyperbola model.

    A ``GeometryError``, so callers that catch a model that does not fit catch this too.
    """


class SimulationError(FgRfidError):
    """A simulator was asked for something it cannot simulate (unknown scenario, bad option)."""


class CheckoutError(FgRfidError):
    """A command needs a checkout of the fg_rfid repository (``fg-rfid bench`` runs its
    comparisons) and none holds the current directory or the installed package."""


class RowRejected(Exception):
    """One row of an imported log cannot become a message: ``reason`` groups such rows in the
    import report, ``detail`` is this row's value. Never reaches a user as an error: every
    importer catches it and reports the row (``fg_rfid.importers.report.Rejection``)."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(reason)
        self.reason = reason
        self.detail = detail


class ExportError(FgRfidError):
    """Estimates cannot be written out (an output file or folder that cannot be written, a
    server port that cannot be opened)."""


class TrainingUnavailableError(FgRfidError):
    """Training a hyperbola network needs torch, which is an optional extra (``fg-rfid[train]``)."""
