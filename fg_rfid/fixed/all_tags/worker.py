"""A worker of the ``local`` engine: ``python -m fg_rfid.fixed.all_tags.worker READ_FD WRITE_FD``.

Started by ``engines.LocalEngine`` with the two ends of its pipes; it serves its group of
trackers (``engines.serve``) until the driver says stop or closes the pipe.
"""

from __future__ import annotations

import signal
import sys
from multiprocessing.connection import Connection

from fg_rfid.fixed.all_tags.engines import serve


class _Ends:
    """The worker's ends of its two pipes as one connection."""

    def __init__(self, read_fd: int, write_fd: int):
        self.down = Connection(read_fd, writable=False)
        self.up = Connection(write_fd, readable=False)

    def recv(self) -> object:
        return self.down.recv()

    def send(self, message: object) -> None:
        self.up.send(message)


def main(argv: list[str]) -> None:
    # Ctrl-C reaches the whole process group: the driver ends the run and closes the pipes,
    # which ends this loop; the worker itself must not die mid-answer with a traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    serve(_Ends(int(argv[0]), int(argv[1])))


if __name__ == "__main__":
    main(sys.argv[1:])
