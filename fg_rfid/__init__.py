"""fg_rfid: find and track UHF RFID tags from the phase of the reader's signal.

The conventions (units, frames, the phase model) are those of the contract, docs/contract.md,
summarised with what the code adds in docs/conventions.md.
"""

from fg_rfid.errors import (
    EstimationError,
    ExportError,
    FgRfidError,
    GeometryError,
    ImportFormatError,
    RecordingError,
    SessionError,
    TrainingUnavailableError,
)

__version__ = "0.1.0"

__all__ = [
    "EstimationError",
    "ExportError",
    "FgRfidError",
    "GeometryError",
    "ImportFormatError",
    "RecordingError",
    "SessionError",
    "TrainingUnavailableError",
    "__version__",
]
