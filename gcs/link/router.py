"""Links and routing: several links at once, vehicles found by sysid, replies on the link last heard.

A `Link` is one transport with its decoder(s), counters and encoder; the
`Router` owns the links, remembers for every sysid the link (and peer on
that link) it was last heard on, hands every decoded message to its
subscribers, and writes every frame in and out to the tlog.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Callable

from gcs.protocol.dialect import mavlink

from .address import LinkAddress, parse_address
from .codec import (FAST_FRAMING, SIGNING_EPOCH, FrameDecoder, LinkCounters, SigningPolicy, frame_v2,  # noqa: F401
                    signing_timestamp_now, single_frame_fields)
from .tlog import TlogWriter
from .transport import Peer, Transport, make_transport

log = logging.getLogger(__name__)

PEER_TIMEOUT_S = 30.0  # a udpin peer not heard this long gets no more broadcasts (it went away)


@dataclass(frozen=True)
class RouterSettings:
    sysid: int = 255  # the ground station's own ids (MAVLink convention for a GCS)
    compid: int = 190  # MAV_COMP_ID_MISSIONPLANNER


Subscriber = Callable[[mavlink.MAVLink_message, "Link"], None]
# (payload fields in wire order, the raw frame) -> the answers to send back to the
# sender, or None to leave the frame to the decoder. See `Router.express`.
ExpressHandler = Callable[[tuple, bytes], "list[mavlink.MAVLink_message] | None"]


class Link:
    def __init__(self, address: LinkAddress, router: "Router", index: int) -> None:
        self.address = address
        self.index = index  # also the signing link id
        self.router = router
        self.counters = LinkCounters()
        self.transport: Transport = make_transport(address, self._on_data, self._on_peer_gone)
        self._decoders: dict[Peer, FrameDecoder] = {}
        self._mav = mavlink.MAVLink(None, router.settings.sysid, router.settings.compid)
        self._mav.signing.timestamp = signing_timestamp_now()
        self._mav.signing.link_id = index & 0xFF
        self.peers: set[Peer] = set()
        self._peer_heard: dict[Peer, float] = {}  # udpin: when each peer last sent a sound frame

    def __repr__(self) -> str:
        return f"Link({self.address})"

    # -- in -------------------------------------------------------------------
    def _decoder(self, peer: Peer) -> FrameDecoder:
        if self.transport.datagram:
            peer = None  # datagrams are decoded one at a time: one decoder serves every sender
        dec = self._decoders.get(peer)
        if dec is None:
            dec = FrameDecoder(datagram=self.transport.datagram, counters=self.counters,
                               signing=self.router.signing)
            self._decoders[peer] = dec
        return dec

    def _on_data(self, data: bytes, peer: Peer) -> None:
        # Runs inside transport callbacks (datagram_received, the TCP pump): an
        # exception escaping here would kill a TCP link's reader task silently.
        try:
            if self.router.express and self.transport.datagram and self._express(data, peer):
                return
            msgs = self._decoder(peer).feed(data)
        except Exception:
            log.exception("%s: decoder failed on %d bytes", self, len(data))
            return
        if not msgs:
            return
        now = time.time()
        if peer not in self.peers:
            self.peers.add(peer)  # only a sender of sound frames is a peer (not any stray datagram)
        if self.transport.datagram:
            self._peer_heard[peer] = now
        router = self.router
        tlog = router.tlog
        deliver = router._deliver
        for msg in msgs:
            if tlog is not None:
                tlog.write(bytes(msg.get_msgbuf()), now)
            deliver(msg, self, peer)

    def _express(self, data: bytes, peer: Peer) -> bool:
        """Hand a one-frame datagram to its express handler, if it has one and takes it.

        The frame is checked as the decoder would (CRC, signing policy, not our
        own echo) and booked as it would (counters, sequence, peer, route), but
        no message object is built and the subscribers do not see it: that is
        the point (`Router.express`). Anything else falls back to the decoder.
        """
        if len(data) < 12 or type(data) is not bytes:
            return False
        router = self.router
        src = data[5]
        handler = router.express.get((src, data[7] | (data[8] << 8) | (data[9] << 16)))
        if handler is None or router.tlog is not None or src in router.signing.required:
            return False  # (with a tlog every frame takes the ordinary path: in, then out, in order)
        if src == router.settings.sysid and data[6] == router.settings.compid:
            return False
        fields = single_frame_fields(data)
        if fields is None:
            return False
        if peer not in self.peers:
            self.peers.add(peer)
        self._peer_heard[peer] = time.time()
        route = router.routes.get(src)
        if route is None or route[0] is not self or route[1] != peer:
            router.routes[src] = (self, peer)
        out = handler(fields, data)
        if out is None:
            return False
        self._decoder(peer).count_single(data, len(data))
        if out:  # the answers go back the way the frame came (the route just booked)
            key = router.signing.keys.get(src)
            for msg in out:
                self.send_frame(self.encode(msg, key), peer)
        return True

    def _on_peer_gone(self, peer: Peer) -> None:
        self.peers.discard(peer)
        self._peer_heard.pop(peer, None)
        self._decoders.pop(peer, None)

    def live_peers(self, now: float | None = None) -> list[Peer]:
        """The peers to broadcast to; udpin peers silent for PEER_TIMEOUT_S are forgotten."""
        if self.transport.datagram and self._peer_heard:
            now = time.time() if now is None else now
            for peer, t in list(self._peer_heard.items()):
                if now - t > PEER_TIMEOUT_S:
                    del self._peer_heard[peer]
                    self.peers.discard(peer)
        return list(self.peers)

    # -- out ------------------------------------------------------------------
    def encode(self, msg: mavlink.MAVLink_message, key: bytes | None) -> bytes:
        mav = self._mav
        wire = getattr(msg, "_wire", None)
        if wire is not None and FAST_FRAMING:
            # A payload packed ahead (a mission item): framed here, a few microseconds,
            # where pymavlink's pack would rebuild header objects and buffers per send.
            seq = mav.seq
            mav.seq = (seq + 1) & 0xFF
            if key is None:
                return frame_v2(wire, seq, mav.srcSystem, mav.srcComponent)
            sig = mav.signing
            ts = max(sig.timestamp, signing_timestamp_now())
            sig.timestamp = ts + 1  # strictly increasing per frame, as pymavlink's own signing
            return frame_v2(wire, seq, mav.srcSystem, mav.srcComponent, key, sig.link_id, ts)
        if key is not None:
            mav.signing.secret_key = key
            mav.signing.sign_outgoing = True
            # pymavlink only adds 1 per frame: keep up with the clock, or a vehicle that
            # rebooted refuses our "new stream" as more than a minute old.
            now_ts = signing_timestamp_now()
            if now_ts > mav.signing.timestamp:
                mav.signing.timestamp = now_ts
        else:
            mav.signing.sign_outgoing = False
        frame = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        return frame

    def send_frame(self, frame: bytes, peer: Peer) -> bool:
        ok = self.transport.send(frame, peer)
        if ok:
            self.counters.sent += 1
            self.counters.bytes_out += len(frame)
            if self.router.tlog is not None:
                self.router.tlog.write(frame)
        else:
            self.counters.dropped += 1
        return ok


class Router:
    def __init__(self, settings: RouterSettings | None = None, *, tlog: TlogWriter | None = None,
                 signing: SigningPolicy | None = None) -> None:
        self.settings = settings or RouterSettings()
        self.tlog = tlog
        self.signing = signing or SigningPolicy()
        self.links: list[Link] = []
        self.routes: dict[int, tuple[Link, Peer]] = {}
        self._subscribers: list[Subscriber] = []
        #: (sysid, message id) -> handler. A datagram that is one sound unsigned frame
        #: of that kind goes to the handler as its payload fields, before (and unless the
        #: handler returns None, instead of) decoding and delivery to the subscribers;
        #: the messages it returns are sent back to the sender on the same link.
        #: For the request/answer loops whose round trip is the whole cost: the
        #: fleet answers MISSION_REQUEST(_INT) of a running upload this way. Not
        #: used on stream links, for signed frames, or while a tlog is written.
        self.express: dict[tuple[int, int], ExpressHandler] = {}

    async def open(self, address: str | LinkAddress) -> Link:
        """Open a link (raises AddressError for a bad string, TransportError if it cannot open)."""
        addr = parse_address(address) if isinstance(address, str) else address
        link = Link(addr, self, len(self.links))
        await link.transport.open()
        self.links.append(link)
        return link

    def subscribe(self, fn: Subscriber) -> Callable[[], None]:
        self._subscribers.append(fn)
        return lambda: self._subscribers.remove(fn)

    def _deliver(self, msg: mavlink.MAVLink_message, link: Link, peer: Peer) -> None:
        hdr = msg._header
        src = hdr.srcSystem
        if src == self.settings.sysid and hdr.srcComponent == self.settings.compid:
            return  # our own frame, echoed back by a radio or a broadcast
        route = self.routes.get(src)
        if route is None or route[0] is not link or route[1] != peer:
            self.routes[src] = (link, peer)
        for fn in list(self._subscribers):  # a copy: a subscriber may (un)subscribe
            try:
                fn(msg, link)
            except Exception:  # one subscriber's bug must not starve the others or the link
                log.exception("subscriber %r failed on %s from sysid %d", fn, msg.get_type(), src)

    def send(self, msg: mavlink.MAVLink_message, sysid: int) -> bool:
        """To one vehicle, on the link (and peer) it was last heard on; False if never heard."""
        route = self.routes.get(sysid)
        if route is None:
            return False
        link, peer = route
        return link.send_frame(link.encode(msg, self.signing.keys.get(sysid)), peer)

    def broadcast(self, msg: mavlink.MAVLink_message) -> int:
        """To everyone on every link: each udpin peer heard so far, the remote of the others.

        Signed with the key of the vehicle heard on that peer (a vehicle that requires signing drops
        an unsigned heartbeat, and its GCS failsafe would trip), or with the fleet's one key when all
        vehicles share it; unsigned to a peer no keyed vehicle was heard on. One frame per key and
        link: a frame per peer would spend a sequence number per peer, which every vehicle would
        count as loss.
        """
        shared = set(self.signing.keys.values())
        fleet_key = next(iter(shared)) if len(shared) == 1 else None
        n = 0
        for link in self.links:
            peers = link.live_peers() if link.address.kind in ("udpin", "tcpin") else [None]
            by_key: dict[bytes | None, list[Peer]] = {}
            for peer in peers:
                key = fleet_key if fleet_key is not None else self._key_heard_on(link, peer)
                by_key.setdefault(key, []).append(peer)
            for key, group in by_key.items():
                frame = link.encode(msg, key)
                for peer in group:
                    n += link.send_frame(frame, peer)
        return n

    def _key_heard_on(self, link: Link, peer: Peer) -> bytes | None:
        """The key of a keyed vehicle last heard on this link and peer, if any."""
        for sysid, (l, p) in self.routes.items():
            if l is link and p == peer and sysid in self.signing.keys:
                return self.signing.keys[sysid]
        return None

    async def close(self) -> None:
        for link in self.links:
            await link.transport.close()
        if self.tlog is not None:
            self.tlog.close()
