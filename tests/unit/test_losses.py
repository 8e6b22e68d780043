"""The loss accounting core of the recorder: sequence gaps per key and stalls (no bus)."""

from __future__ import annotations

from runtime.recording.losses import MAX_LISTED, Losses, SeqTracker


def test_a_jump_in_seq_is_a_gap_of_the_missing_count() -> None:
    t = SeqTracker()
    gaps = [t.observe("p/a", s, 10 * s) for s in (5, 6, 7, 11, 12, 20)]
    found = [(g.after_seq, g.next_seq, g.lost, g.rx_ns) for g in gaps if g is not None]
    assert found == [(7, 11, 3, 110), (12, 20, 7, 200)]


def test_keys_are_followed_separately_and_none_seq_is_ignored() -> None:
    t = SeqTracker()
    for s in range(3):
        assert t.observe("p/a", s, 0) is None
        assert t.observe("p/b", 100 + s, 0) is None
        assert t.observe("p/c", None, 0) is None
    assert t.observe("p/b", 104, 0).lost == 1
    assert t.observe("p/a", 3, 0) is None


def test_a_restart_and_two_publishers_on_one_key_are_not_losses() -> None:
    t = SeqTracker()
    for s in range(50, 60):
        assert t.observe("p/ev", s, 0) is None
    for s in range(0, 5):  # a second publisher (or a restart) counting from 0
        assert t.observe("p/ev", s, 0) is None
    for a, b in zip(range(60, 70), range(5, 15), strict=True):  # interleaved
        assert t.observe("p/ev", a, 0) is None
        assert t.observe("p/ev", b, 0) is None
    gap = t.observe("p/ev", 72, 0)  # 70 and 71 of the first publisher lost
    assert gap is not None and (gap.after_seq, gap.lost) == (69, 2)


def test_gaps_on_a_learned_key_or_a_long_stall_make_it_incomplete() -> None:
    t = SeqTracker()
    ms = 1_000_000
    losses = Losses(["p/slave/*/measured_cp"], stall_s=0.5, max_gap_s=0.1)
    for key in ("p/master/right/measured_cp", "p/slave/right/measured_cp"):
        t.observe(key, 0, 0, 0)
    losses.add_gap(t.observe("p/master/right/measured_cp", 4, 1, 900 * ms))
    losses.add_stall(5, 0.3)
    losses.add_gap(t.observe("p/slave/right/measured_cp", 3, 9, 12 * ms))  # 12 ms: tolerated
    assert losses.complete and losses.reasons() == []
    meta = losses.metadata()
    assert meta["lost"] == {"p/master/right/measured_cp": 3, "p/slave/right/measured_cp": 2}
    assert meta["stall_count"] == 1 and meta["gaps"][1]["span_s"] == 0.012
    losses.add_gap(t.observe("p/slave/right/measured_cp", 40, 9, 212 * ms))  # 200 ms hole
    assert not losses.complete
    assert losses.reasons() == [
        "p/slave/right/measured_cp: 38 message(s) lost in 2 gap(s), 1 longer than 0.1 s "
        "(longest 0.200 s)"
    ]
    losses.add_stall(9, 3.02)
    assert losses.reasons()[-1] == "recorder stalled 1 time(s) longer than 0.5 s (longest 3.02 s)"
    assert losses.metadata()["missing"] == losses.reasons()


def test_listings_are_bounded_but_the_totals_count_everything() -> None:
    losses = Losses(["p/x"], stall_s=0.5)
    t = SeqTracker()
    t.observe("p/x", 0, 0)
    for i in range(1, 200):
        losses.add_gap(t.observe("p/x", 2 * i, i))
        losses.add_stall(i, 0.2)
    losses.add_stall(999, 2.0)  # a long stall after the listing is full still counts
    meta = losses.metadata()
    assert len(meta["gaps"]) == MAX_LISTED and meta["gap_count"] == {"p/x": 199}
    assert meta["lost"] == {"p/x": 199} and meta["stall_count"] == 200
    assert "longest 2.00 s" in losses.reasons()[-1]


def test_a_learned_stream_missing_at_either_end_makes_it_incomplete() -> None:
    ms = 1_000_000
    losses = Losses(["p/slave/*/measured_cp"], max_gap_s=0.1)
    for t in range(50, 900, 4):  # 250 Hz from 50 ms after the start to 900 ms
        losses.seen("p/slave/right/measured_cp", t * ms)
        losses.seen("p/master/right/measured_cp", 0)  # not a learned stream
    losses.check_ends(0, 990 * ms)
    assert losses.complete  # 50 ms at the start and 94 ms at the end: within 0.1 s
    losses.check_ends(-100 * ms, 1500 * ms)
    assert losses.reasons() == [
        "p/slave/right/measured_cp: the first 0.150 s after the start missing",
        "p/slave/right/measured_cp: the last 0.602 s before the end missing",
    ]
    assert losses.metadata()["missing"] == losses.reasons()


def test_a_stall_alone_counts_only_when_stall_s_is_set() -> None:
    assert Losses(["p/x"]).complete
    quiet = Losses(["p/x"])
    quiet.add_stall(1, 5.0)
    assert quiet.complete and quiet.metadata()["stall_count"] == 1
    strict = Losses(["p/x"], stall_s=1.0)
    strict.add_stall(1, 5.0)
    assert not strict.complete
