"""STATUSTEXT chunks joined into whole texts (gcs/protocol/statustext.py), sans I/O."""

from __future__ import annotations

from gcs.protocol.statustext import MAX_CHUNKS, MAX_OPEN, STALE_S, StatusTextJoiner

LONG = "PreArm: Compass not calibrated, check COMPASS_OFS params; and GPS: waiting for 3D fix"  # 85 chars


def chunks(text: str) -> list[str]:
    return [text[k:k + 50] for k in range(0, len(text) + 1, 50)]  # the last shorter than 50 (maybe empty)


def test_a_single_message_text_is_given_at_once() -> None:
    assert StatusTextJoiner().feed(4, "Takeoff detected\x00\x00") == [(4, "Takeoff detected")]


def test_chunks_of_one_id_are_one_text_and_duplicates_count_once() -> None:
    j = StatusTextJoiner()
    parts = chunks(LONG)
    assert len(parts) == 2
    assert j.feed(3, parts[0], 7, 0) == []
    assert j.feed(3, parts[0], 7, 0) == []  # a duplicated frame
    assert j.feed(3, parts[1], 7, 1) == [(3, LONG)]
    hundred = "x" * 100  # a multiple of 50: an empty chunk ends it
    assert [j.feed(2, p, 8, k) for k, p in enumerate(chunks(hundred))][-1] == [(2, hundred)]


def test_a_text_whose_chunks_stop_is_given_as_far_as_it_came() -> None:
    j = StatusTextJoiner()
    parts = chunks(LONG)
    assert j.feed(3, parts[0], 7, 0, now=10.0) == []
    assert j.feed(6, "Mission: 3 WP", 0, 0, now=10.5) == [(6, "Mission: 3 WP")]  # others may come between
    # its last chunk lost: the first message after STALE_S gives it as far as it came
    assert j.feed(6, "Mission: 4 WP", 0, 0, now=10.0 + STALE_S + 0.1) == [(3, parts[0] + "..."),
                                                                         (6, "Mission: 4 WP")]
    assert j.feed(3, parts[1], 9, 1, now=20.0) == [(3, "..." + parts[1])]  # its first chunk lost
    assert j.feed(3, "a" * 50, 10, 0, now=20.0) == [] and j.feed(3, "b", 10, 2, now=20.0) == [(3, "a" * 50 + "...b")]
    runaway = [j.feed(1, "z" * 50, 11, k, now=20.0) for k in range(MAX_CHUNKS)]
    assert runaway[-1] == [(1, "z" * 50 * MAX_CHUNKS + "...")] and not any(runaway[:-1])


def test_two_texts_chunked_at_once_are_both_joined() -> None:
    j = StatusTextJoiner()
    a, b = chunks(LONG), chunks(LONG.upper())
    assert j.feed(3, a[0], 1, 0) == [] and j.feed(4, b[0], 2, 0) == []
    assert j.feed(3, a[1], 1, 1) == [(3, LONG)] and j.feed(4, b[1], 2, 1) == [(4, LONG.upper())]
    for ident in range(100, 100 + MAX_OPEN):  # past MAX_OPEN texts waiting, the oldest is given as it is
        got = j.feed(2, "c" * 50, ident, 0)
    assert got == [] and j.feed(2, "d" * 50, 999, 0) == [(2, "c" * 50 + "...")]
