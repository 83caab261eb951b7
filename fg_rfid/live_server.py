"""``track --live --serve [PORT]``: positions over Foxglove's WebSocket protocol as they are estimated.

A :class:`LiveServer` is a ``foxglove-sdk`` WebSocket server (Foxglove's WebSocket protocol,
subprotocol ``foxglove.sdk.v1`` since foxglove-sdk 0.30, formerly ``foxglove.websocket.v1``)
on the loopback interface only, with the topics and JSON messages
of the ``--out`` files (``fg_rfid.export.foxglove``): ``/estimate/tag``,
``/estimate/uncertainty`` and ``/setup/antennas``, frame ``world``. In Foxglove: *Open
connection*, *Foxglove WebSocket*, ``ws://127.0.0.1:PORT``.
"""

from __future__ import annotations

from typing import Any

from fg_rfid.errors import ExportError
from fg_rfid.estimate import TrackPoint
from fg_rfid.export import messages as fm
from fg_rfid.export.foxglove import ANTENNAS, ESTIMATE_SCHEMAS, TAG, UNCERTAINTY, schema_bytes

DEFAULT_PORT = 8765
LOOPBACK = "127.0.0.1"
#: How often the antennas are sent again, so that a viewer that connects late sees them, seconds.
ANTENNAS_PERIOD_S = 1.0
FRAME = "world"


class LiveServer:
    """A WebSocket server that publishes a fixed-antenna track; use as a context manager.

    Args:
        antennas: antenna port -> ``(x, y, z)``, drawn on ``/setup/antennas``.
        port: the TCP port (0: any free one; :attr:`port` says which).
        height_m: the height drawn for 2-D positions.

    Raises:
        ExportError: the port cannot be opened.
    """

    def __init__(self, antennas: dict[int, tuple[float, float, float]], port: int = DEFAULT_PORT, height_m: float = 0.0):
        import foxglove

        self.antennas = antennas
        self.height_m = height_m
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name="fg-rfid track", host=LOOPBACK, port=port, context=self._context)
        except Exception as exc:  # noqa: BLE001 - the SDK raises untyped errors for a busy port
            raise ExportError(f"cannot serve on {LOOPBACK}:{port}: {exc}") from None
        self._channels: dict[str, Any] = {
            topic: foxglove.Channel(
                topic, message_encoding="json", context=self._context,
                schema=foxglove.Schema(name=ESTIMATE_SCHEMAS[topic], encoding="jsonschema", data=schema_bytes(ESTIMATE_SCHEMAS[topic])),
            )
            for topic in (TAG, UNCERTAINTY, ANTENNAS)
        }
        self._antennas_due_ns: int | None = None

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return int(self._server.port)

    @property
    def url(self) -> str:
        return f"ws://{LOOPBACK}:{self.port}"

    def _log(self, topic: str, t_ns: int, message: dict[str, Any]) -> None:
        self._channels[topic].log(message, log_time=int(t_ns))

    def publish(self, point: TrackPoint) -> None:
        """Sends one position, its 1-sigma ellipse, and (once a second) the antennas."""
        z = self.height_m if point.z is None else point.z
        if self._antennas_due_ns is None or point.t_ns >= self._antennas_due_ns:
            self._log(ANTENNAS, point.t_ns, fm.scene_update([fm.antennas_entity(point.t_ns, FRAME, self.antennas)]))
            self._antennas_due_ns = point.t_ns + int(ANTENNAS_PERIOD_S * 1e9)
        self._log(TAG, point.t_ns, fm.pose_in_frame(point.t_ns, FRAME, point.x, point.y, z))
        cov = fm.covariance_of(point.sigma_x, point.sigma_y, point.covariance)
        if cov is not None:
            self._log(UNCERTAINTY, point.t_ns, fm.scene_update([fm.ellipse_entity(point.t_ns, FRAME, "tag", point.x, point.y, z, cov)]))

    def close(self) -> None:
        """Stops the server."""
        self._server.stop()

    def __enter__(self) -> LiveServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
