"""STATUSTEXT chunks joined into whole texts, sans I/O.

common.xml, STATUSTEXT: ``text`` is 50 characters; a longer text goes as
several messages sharing a non-zero ``id``, ``chunk_seq`` counting from 0,
"the final chunk ... terminated by a null" (so it is shorter than 50; a text
of exactly 100 characters ends with an empty chunk). ``id`` 0 is a text of
one message. PX4 and ArduPilot send their long pre-arm and failsafe reasons
this way; shown chunk by chunk, the reason was cut in the middle of a word.

A chunk can be lost: a text whose chunks stop coming is given as it is, with
``...`` where it broke off, at the first message after `STALE_S` (message
time, as the caller gives it), or when `MAX_CHUNKS` have come without an
end.  Texts of other ids, and single-message ones, may come between a
text's chunks.  The chunk ids are the sending component's: keep one joiner
per component.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["MAX_CHUNKS", "MAX_OPEN", "STALE_S", "StatusTextJoiner"]

CHUNK = 50  # characters in one STATUSTEXT.text
MAX_CHUNKS = 32  # a text longer than this many chunks is given as far as it came (no sender goes near it)
MAX_OPEN = 8  # texts waiting for chunks at once; past it the oldest is given as it is
STALE_S = 2.0  # a text whose chunks have stopped this long is given as it is


@dataclass
class StatusTextJoiner:
    """Feed every STATUSTEXT of one component; `feed` returns the texts it completes, (severity, text)."""

    # id -> (severity, the chunks so far, the chunk_seq expected next, when its first chunk came)
    _open: dict[int, tuple[int, list[str], int, float]] = field(default_factory=dict)

    def feed(self, severity: int, text: str, ident: int = 0, chunk_seq: int = 0,
             now: float = 0.0) -> list[tuple[int, str]]:
        text = text.split("\x00", 1)[0]
        done = self._broken([i for i, (_, _, _, t0) in self._open.items() if now - t0 > STALE_S])
        if ident == 0:
            return [*done, (severity, text)]
        if ident not in self._open:
            if len(self._open) >= MAX_OPEN:
                done += self._broken([next(iter(self._open))])
            self._open[ident] = (severity, ["..."] if chunk_seq > 0 else [], chunk_seq, now)  # its start lost
        sev, chunks, expected, t0 = self._open[ident]
        if chunk_seq < expected:  # a duplicate (or a reordered late copy): already in
            return done
        if chunk_seq > expected:  # chunks lost in between
            chunks.append("...")
        chunks.append(text)
        self._open[ident] = (sev, chunks, chunk_seq + 1, t0)
        if len(text) < CHUNK or len(chunks) >= MAX_CHUNKS:
            del self._open[ident]
            done.append((sev, "".join(chunks) + ("" if len(text) < CHUNK else "...")))
        return done

    def _broken(self, idents: list[int]) -> list[tuple[int, str]]:
        """The texts ``idents`` as far as they came, marked where they broke off."""
        out = []
        for i in idents:
            sev, chunks, _, _ = self._open.pop(i)
            out.append((sev, "".join(chunks) + "..."))
        return out
