"""STATUSTEXT chunks joined into whole texts, sans I/O.

common.xml, STATUSTEXT: ``text`` is 50 characters; a longer text goes as
several messages sharing a non-zero ``id``, ``chunk_seq`` counting from 0,
"the final chunk ... terminated by a null" (so it is shorter than 50; a text
of exactly 100 characters ends with an empty chunk). ``id`` 0 is a text of
one message. PX4 and ArduPilot send their long pre-arm and failsafe reasons
this way; shown chunk by chunk, the reason was cut in the middle of a word.

A chunk can be lost: a text whose chunks stop coming is given as it is, with
``...`` where it broke off, when a text with another id starts or when
`MAX_CHUNKS` have come without an end.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["MAX_CHUNKS", "StatusTextJoiner"]

CHUNK = 50  # characters in one STATUSTEXT.text
MAX_CHUNKS = 32  # a text longer than this many chunks is given as far as it came (no sender goes near it)


@dataclass
class StatusTextJoiner:
    """Feed every STATUSTEXT of one vehicle; `feed` returns the texts it completes, (severity, text)."""

    # id -> (severity, the chunks so far, the chunk_seq expected next)
    _open: dict[int, tuple[int, list[str], int]] = field(default_factory=dict)

    def feed(self, severity: int, text: str, ident: int = 0, chunk_seq: int = 0) -> list[tuple[int, str]]:
        text = text.split("\x00", 1)[0]
        if ident == 0:
            return [*self._flush_all(), (severity, text)]
        done: list[tuple[int, str]] = []
        if ident not in self._open:
            done += self._flush_all()  # another text began: the one before lost its end
            self._open[ident] = (severity, ["..."] if chunk_seq > 0 else [], chunk_seq)  # its start was lost
        sev, chunks, expected = self._open[ident]
        if chunk_seq < expected:  # a duplicate (or a reordered late copy): already in
            return done
        if chunk_seq > expected:  # chunks lost in between
            chunks.append("...")
        chunks.append(text)
        self._open[ident] = (sev, chunks, chunk_seq + 1)
        if len(text) < CHUNK or len(chunks) >= MAX_CHUNKS:
            del self._open[ident]
            done.append((sev, "".join(chunks) + ("" if len(text) < CHUNK else "...")))
        return done

    def _flush_all(self) -> list[tuple[int, str]]:
        out = [(sev, "".join(chunks) + "...") for sev, chunks, _ in self._open.values()]
        self._open.clear()
        return out
