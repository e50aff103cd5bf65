"""A TCP relay on loopback that stands for a robot's network link, and can be cut.

``handover up --topology per-robot`` connects each robot's router to the site router through
one of these, so that the link can be taken away for a while (``--cut-uplink``): :meth:`cut`
closes every relayed connection at once (both routers see the link drop) and, until the cut
ends, closes each new one as soon as it is accepted (the robot router's retries fail). After
the cut, the next try of the robot router gets through and the routers link again.
"""

from __future__ import annotations

import socket
import threading
import time


class LinkRelay:
    """Relay TCP connections from ``127.0.0.1:<port>`` (``endpoint``) to ``target``
    (``host:port``); :meth:`cut` takes the link away for some seconds."""

    def __init__(self, target_host: str, target_port: int) -> None:
        self.target = (target_host, target_port)
        self._server = socket.create_server(("127.0.0.1", 0))
        self.port = self._server.getsockname()[1]
        self._lock = threading.Lock()
        self._open: list[socket.socket] = []
        self._cut_until = 0.0
        self._closed = False
        self.cuts = 0
        threading.Thread(target=self._accept, daemon=True, name="relay-accept").start()

    @classmethod
    def to_endpoint(cls, endpoint: str) -> LinkRelay:
        """A relay to a ``tcp/HOST:PORT`` Zenoh endpoint (0.0.0.0 is reached on loopback)."""
        proto, _, addr = endpoint.partition("/")
        host, _, port = addr.rpartition(":")
        if proto != "tcp" or not host or not port.isdigit():
            raise ValueError(f"the site router's endpoint must be tcp/HOST:PORT, got {endpoint!r}")
        host = "127.0.0.1" if host in ("0.0.0.0", "[::]") else host.strip("[]")
        return cls(host, int(port))

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    @property
    def is_cut(self) -> bool:
        return time.monotonic() < self._cut_until

    def cut(self, seconds: float) -> None:
        """Drop every relayed connection now, and refuse new ones for ``seconds``."""
        if seconds <= 0:
            raise ValueError(f"a cut lasts > 0 s, got {seconds}")
        with self._lock:
            self._cut_until = time.monotonic() + seconds
            self.cuts += 1
            doomed, self._open = self._open, []
        for s in doomed:
            _close(s)

    def close(self) -> None:
        self._closed = True
        _close(self._server)
        with self._lock:
            doomed, self._open = self._open, []
        for s in doomed:
            _close(s)

    def __enter__(self) -> LinkRelay:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _accept(self) -> None:
        while not self._closed:
            try:
                conn, _ = self._server.accept()
            except OSError:
                return
            if self.is_cut:
                _close(conn)
                continue
            try:
                upstream = socket.create_connection(self.target, timeout=2.0)
                upstream.settimeout(None)
            except OSError:
                _close(conn)
                continue
            for s in (conn, upstream):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._open += [conn, upstream]
            for a, b in ((conn, upstream), (upstream, conn)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True,
                                 name="relay-pump").start()

    def _pump(self, src: socket.socket, dst: socket.socket) -> None:
        try:
            while True:
                data = src.recv(65536)
                if not data:
                    break
                dst.sendall(data)
        except OSError:
            pass
        finally:
            with self._lock:
                self._open = [s for s in self._open if s not in (src, dst)]
            _close(src)
            _close(dst)


def _close(s: socket.socket) -> None:
    try:
        s.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    s.close()
