"""asyncio byte transports for MAVLink links: UDP in/out, TCP client/server, serial.

No blocking reads and no threads: UDP and TCP use asyncio's own
transports, serial uses pyserial in non-blocking mode with the event
loop watching its file descriptor.  Every transport hands received bytes
to ``on_data(data, peer)``, where ``peer`` names who sent them (a UDP
address, a TCP connection number, or None for a single-peer transport),
and sends with ``send(data, peer)``.
"""

from __future__ import annotations

import asyncio
import itertools
import os
import socket
from typing import Callable, Hashable

from .address import LinkAddress

Peer = Hashable | None
OnData = Callable[[bytes, Peer], None]
OnPeerGone = Callable[[Peer], None]


def _reason(exc: OSError) -> object:
    """Why a socket call failed: uvloop's own error keeps the OS reason ("Address already in use") in its cause."""
    cause = exc.__cause__ if isinstance(exc.__cause__, OSError) else None
    return exc.strerror or (cause.strerror if cause is not None and cause.strerror else None) or exc


class TransportError(OSError):
    pass


# Bytes a stream transport may hold for a peer that does not read (a stalled TCP
# client, a radio bridge that stopped draining): past it, frames are dropped and
# counted instead of piling up in memory. 256 KiB is over a second of a 100-vehicle
# fleet's own traffic; every protocol that needs its frames through retries them
# (missions, commands), and telemetry requests and heartbeats are superseded anyway.
HIGH_WATER = 256 * 1024


def _write_bounded(owner: "Transport", writer: asyncio.StreamWriter, data: bytes) -> bool:
    if writer.transport.get_write_buffer_size() + len(data) > owner.high_water:
        owner.send_dropped += 1
        return False
    writer.write(data)
    return True


class Transport:
    """Base: subclasses implement open/send/close."""

    datagram = False

    def __init__(self, address: LinkAddress, on_data: OnData, on_peer_gone: OnPeerGone | None = None) -> None:
        self.address = address
        self.on_data = on_data
        self.on_peer_gone = on_peer_gone or (lambda peer: None)
        self.high_water = HIGH_WATER
        self.send_errors = 0
        self.send_dropped = 0  # refused because the peer does not keep up (see HIGH_WATER)
        self.reconnects = 0

    async def open(self) -> None:
        raise NotImplementedError

    def send(self, data: bytes, peer: Peer = None) -> bool:
        raise NotImplementedError

    async def close(self) -> None:
        raise NotImplementedError

    @property
    def local_address(self) -> tuple[str, int] | None:
        return None


class _Datagram(asyncio.DatagramProtocol):
    def __init__(self, owner: "UdpTransport") -> None:
        self.owner = owner
        # The link's handler itself, not a method that calls it: one call less per
        # datagram (a mission upload is one datagram per item each way).
        self.datagram_received = owner.on_data  # type: ignore[method-assign]

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        sock = transport.get_extra_info("socket")
        if sock is not None:  # 100 vehicles at 10 Hz burst well past the default buffer
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
            except OSError:
                pass

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.owner.on_data(data, addr)

    def error_received(self, exc: Exception) -> None:
        self.owner.send_errors += 1  # ICMP unreachable: nobody listening (yet)


class UdpTransport(Transport):
    """``udpin`` binds and answers whoever sent; ``udpout`` sends to a fixed address."""

    datagram = True

    def __init__(self, address: LinkAddress, on_data: OnData, on_peer_gone: OnPeerGone | None = None) -> None:
        super().__init__(address, on_data, on_peer_gone)
        self._t: asyncio.DatagramTransport | None = None
        self._remote: tuple[str, int] | None = None

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        a = self.address
        try:
            if a.kind == "udpin":
                self._t, _ = await loop.create_datagram_endpoint(lambda: _Datagram(self), local_addr=(a.host, a.port))
            else:
                self._remote = (a.host, a.port)
                self._t, _ = await loop.create_datagram_endpoint(lambda: _Datagram(self), remote_addr=self._remote)
        except OSError as exc:
            raise TransportError(f"{a}: {_reason(exc)}") from exc

    def send(self, data: bytes, peer: Peer = None) -> bool:
        if self._t is None:
            return False
        if self._remote is not None:
            self._t.sendto(data)
            return True
        if peer is None:
            return False
        self._t.sendto(data, peer)  # type: ignore[arg-type]
        return True

    async def close(self) -> None:
        if self._t is not None:
            self._t.close()
            self._t = None

    @property
    def local_address(self) -> tuple[str, int] | None:
        return self._t.get_extra_info("sockname")[:2] if self._t else None


class TcpClientTransport(Transport):
    """``tcp``: connect, and reconnect with a growing pause when the server goes away."""

    def __init__(self, address: LinkAddress, on_data: OnData, on_peer_gone: OnPeerGone | None = None,
                 retry_s: float = 1.0, max_retry_s: float = 10.0) -> None:
        super().__init__(address, on_data, on_peer_gone)
        self._writer: asyncio.StreamWriter | None = None
        self._task: asyncio.Task | None = None
        self._closing = False
        self._retry_s = retry_s
        self._max_retry_s = max_retry_s
        self.connected = asyncio.Event()

    async def open(self) -> None:
        await self._connect()  # the first connection must work: a wrong address is an error now
        self._task = asyncio.create_task(self._pump())

    async def _connect(self) -> None:
        a = self.address
        try:
            reader, self._writer = await asyncio.open_connection(a.host, a.port)
        except OSError as exc:
            raise TransportError(f"{a}: {_reason(exc)}") from exc
        self._reader = reader
        self.connected.set()

    async def _pump(self) -> None:
        delay = self._retry_s
        while not self._closing:
            try:
                data = await self._reader.read(65536)
            except (ConnectionError, OSError):
                data = b""
            if data:
                self.on_data(data, None)
                delay = self._retry_s
                continue
            self.connected.clear()
            self.on_peer_gone(None)
            if self._writer is not None:
                self._writer.close()
                self._writer = None
            while not self._closing:
                await asyncio.sleep(delay)
                try:
                    await self._connect()
                    self.reconnects += 1
                    break
                except TransportError:
                    delay = min(delay * 2, self._max_retry_s)

    def send(self, data: bytes, peer: Peer = None) -> bool:
        if self._writer is None or self._writer.is_closing():
            return False
        return _write_bounded(self, self._writer, data)

    async def close(self) -> None:
        self._closing = True
        if self._task:
            self._task.cancel()
            try:
                await self._task
            except (asyncio.CancelledError, Exception):
                pass
        if self._writer is not None:
            self._writer.close()


class TcpServerTransport(Transport):
    """``tcpin``: accept connections; each connection is a peer."""

    def __init__(self, address: LinkAddress, on_data: OnData, on_peer_gone: OnPeerGone | None = None) -> None:
        super().__init__(address, on_data, on_peer_gone)
        self._server: asyncio.base_events.Server | None = None
        self._writers: dict[int, asyncio.StreamWriter] = {}
        self._ids = itertools.count(1)

    async def open(self) -> None:
        a = self.address
        try:
            self._server = await asyncio.start_server(self._client, a.host, a.port)
        except OSError as exc:
            raise TransportError(f"{a}: {_reason(exc)}") from exc

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        cid = next(self._ids)
        self._writers[cid] = writer
        try:
            while True:
                data = await reader.read(65536)
                if not data:
                    break
                self.on_data(data, cid)
        except (ConnectionError, OSError):
            pass
        finally:
            self._writers.pop(cid, None)
            writer.close()
            self.on_peer_gone(cid)

    def send(self, data: bytes, peer: Peer = None) -> bool:
        targets = [self._writers[peer]] if peer in self._writers else \
            (list(self._writers.values()) if peer is None else [])
        ok = False
        for w in targets:
            ok = _write_bounded(self, w, data) or ok  # a stalled client does not hold up the others
        return ok

    async def close(self) -> None:
        for w in list(self._writers.values()):
            w.close()
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()

    @property
    def local_address(self) -> tuple[str, int] | None:
        if self._server and self._server.sockets:
            return self._server.sockets[0].getsockname()[:2]
        return None


class SerialTransport(Transport):
    """``serial``: pyserial, non-blocking, read when the event loop says the fd is readable.

    A USB radio that is unplugged makes reads fail (EIO) or return nothing:
    the port is closed, the link's peer is gone, and the device path is
    reopened with a growing pause (``retry_s`` doubling up to ``max_retry_s``,
    as the TCP client) until it is back -- plugged in again, the same path
    (``/dev/serial/by-id/...`` is the stable name to give). Only the first
    open must work: a wrong device is an error at once.
    """

    def __init__(self, address: LinkAddress, on_data: OnData, on_peer_gone: OnPeerGone | None = None,
                 retry_s: float = 1.0, max_retry_s: float = 10.0) -> None:
        super().__init__(address, on_data, on_peer_gone)
        self._port = None
        self._fd: int | None = None
        self._retry_s = retry_s
        self._max_retry_s = max_retry_s
        self._reconnect: asyncio.Task | None = None
        self._closing = False
        self.connected = asyncio.Event()

    async def open(self) -> None:
        self._open_port()

    def _open_port(self) -> None:
        import serial  # pyserial

        a = self.address
        try:
            self._port = serial.Serial(a.device, a.baud, timeout=0, write_timeout=0, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TransportError(f"{a}: {exc}") from exc
        self._fd = self._port.fileno()
        asyncio.get_running_loop().add_reader(self._fd, self._readable)
        self.connected.set()

    def _readable(self) -> None:
        try:
            data = os.read(self._fd, 65536)  # type: ignore[arg-type]
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if data:
            self.on_data(data, None)
        else:  # the device went away (USB unplugged)
            self._lost()

    def _lost(self) -> None:
        self._drop_port()
        self.on_peer_gone(None)
        if not self._closing and self._reconnect is None:
            self._reconnect = asyncio.get_running_loop().create_task(self._reopen())

    def _drop_port(self) -> None:
        self.connected.clear()
        if self._fd is not None:
            try:
                asyncio.get_running_loop().remove_reader(self._fd)
            except (ValueError, OSError, RuntimeError):
                pass
            self._fd = None
        if self._port is not None:
            try:
                self._port.close()
            except Exception:
                pass
            self._port = None

    async def _reopen(self) -> None:
        delay = self._retry_s
        try:
            while not self._closing:
                await asyncio.sleep(delay)
                try:
                    self._open_port()
                except TransportError:
                    delay = min(delay * 2, self._max_retry_s)
                    continue
                self.reconnects += 1
                return
        finally:
            self._reconnect = None

    def send(self, data: bytes, peer: Peer = None) -> bool:
        if self._port is None:
            return False
        import serial  # pyserial

        try:
            self._port.write(data)
        except serial.SerialTimeoutException:
            self.send_dropped += 1  # the UART's buffer is full (write_timeout=0: never block)
            return False
        except Exception:
            self.send_errors += 1  # an unplugged device: the read side notices and reconnects
            return False
        return True

    async def close(self) -> None:
        self._closing = True
        if self._reconnect is not None:
            self._reconnect.cancel()
            try:
                await self._reconnect
            except (asyncio.CancelledError, Exception):
                pass
        self._drop_port()


def make_transport(address: LinkAddress, on_data: OnData, on_peer_gone: OnPeerGone | None = None) -> Transport:
    if address.kind in ("udpin", "udpout"):
        return UdpTransport(address, on_data, on_peer_gone)
    if address.kind == "tcp":
        return TcpClientTransport(address, on_data, on_peer_gone)
    if address.kind == "tcpin":
        return TcpServerTransport(address, on_data, on_peer_gone)
    return SerialTransport(address, on_data, on_peer_gone)
