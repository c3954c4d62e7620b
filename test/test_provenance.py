"""Which message is the run's own (nodes/provenance.py), without DDS: a foreign publisher copying the
stream's stamps is told apart by its publication sequence."""

from space_stable_ins.nodes.provenance import OwnStream

DT = 5_000_000          # ns, 200 Hz


def test_a_foreign_copy_of_the_next_stamps_is_refused_and_the_run_s_own_taken():
    s = OwnStream()
    own = [(seq, (seq) * DT) for seq in range(1, 101)]
    foreign = [(seq, (50 + seq) * DT + DT) for seq in range(1, 30)]       # the next sample's stamp, its own counter
    taken = []
    it = iter(foreign)
    for seq, ns in own:
        if seq > 50:
            f = next(it, None)
            if f is not None and not s.own("/ssins/imu", *f):
                pass
            elif f is not None:
                taken.append(("foreign", f))
        if s.own("/ssins/imu", seq, ns):
            taken.append(("own", seq))
    assert [x for x in taken if x[0] == "foreign"] == []
    assert [x[1] for x in taken if x[0] == "own"] == list(range(1, 101))
    assert s.foreign["/ssins/imu"] == 29 and s.foreign_span["/ssins/imu"][0] == 52 * DT


def test_lost_messages_of_the_run_stay_its_own():
    s = OwnStream()
    assert s.own("/t", 1, DT) and s.own("/t", 2, 2 * DT)
    assert s.own("/t", 7, 7 * DT)                # five lost: sequence and stamp advance alike
    assert not s.own("/t", 3, 8 * DT)            # another counter
    assert s.own("/t", None, 9 * DT)             # no sequence from the middleware: taken


def test_an_irregular_own_stream_stays_its_own():
    """A step without attitude (its gimbal angles never came) skips a stamp, not the sequence."""
    s = OwnStream()
    assert s.own("/a", 10, 20 * DT) and s.own("/a", 11, 40 * DT) and s.own("/a", 12, 80 * DT)
    assert not s.own("/a", 40, 81 * DT)          # far ahead in sequence, one step in stamp: not ours
    assert s.own("/a", 13, 100 * DT)


def test_a_bad_message_of_the_run_s_publisher_does_not_lock_its_stream_out():
    """A NaN sample (refused for its content, before this check), then an out-of-order stamp, from the
    run's own publisher: the stream goes on with the next sample (it was refused for good before)."""
    s = OwnStream()
    for seq in range(1, 101):
        assert s.own("/ssins/imu", seq, seq * DT)
    s.passed_over("/ssins/imu", 101)                   # NaN: dropped by the guard for its content
    assert not s.own("/ssins/imu", 102, 50 * DT)       # an old stamp: refused, but it keeps its place
    assert all(s.own("/ssins/imu", seq, (seq - 2) * DT) for seq in range(103, 130))     # 101 again, on
    assert s.own("/ssins/imu", 135, 133 * DT)          # five lost: the stamp moved on with the sequence
    assert not s.own("/ssins/imu", 140, 134 * DT)      # far ahead in sequence, one step in stamp: not ours


def test_a_foreign_counter_passed_over_cannot_take_the_run_s_place():
    """Foreign messages refused for their content whose numbers happen to follow the run's: the run's
    next message is still its own."""
    s = OwnStream()
    for seq in range(1, 41):
        assert s.own("/t", seq, seq * DT)
    for seq in (41, 42, 43):                           # a fuzzer's NaNs that happen to continue the numbers
        s.passed_over("/t", seq)
    assert s.own("/t", 41, 41 * DT)                    # the run's next: its own
    assert s.own("/t", 42, 42 * DT)
    assert not s.own("/t", 43, 10 * DT) and s.own("/t", 43, 43 * DT)     # a foreign old stamp on the next number


def test_a_copy_that_catches_up_with_the_run_s_numbers_is_still_refused():
    """A foreign copy publishing faster than the run (20 next stamps per burst, its own counter from 1)
    reaches the run's numbers; once a number came twice, the next number must carry the next stamp."""
    s = OwnStream()
    taken = []
    own_seq, f_seq = 0, 0
    for k in range(400):                            # the run's sample k, number k + 1
        if k >= 200 and k % 2 == 0:                 # a burst every other sample: faster than the run
            for j in range(k + 1, k + 21):
                f_seq += 1
                if s.own("/ssins/imu", f_seq, j * DT):
                    taken.append(("foreign", f_seq, j))
        own_seq += 1
        if s.own("/ssins/imu", own_seq, k * DT):
            taken.append(("own", own_seq, k))
    assert f_seq > own_seq                          # the copy's numbers passed the run's
    assert [x for x in taken if x[0] == "foreign"] == []
    assert [x[2] for x in taken] == list(range(400))
    assert "/ssins/imu" in s.contested and "/ssins/imu" not in s.irregular


def test_an_irregular_stream_beside_another_counter_keeps_its_skipped_steps():
    s = OwnStream()
    assert s.own("/a", 10, 20 * DT) and s.own("/a", 11, 40 * DT) and s.own("/a", 12, 80 * DT)
    assert not s.own("/a", 3, 81 * DT)              # a number given before: two publishers
    assert "/a" in s.contested and "/a" in s.irregular
    assert s.own("/a", 13, 120 * DT)                # the run's next, a step skipped: still its own


def test_a_copy_taken_before_the_run_s_first_message_is_held_and_then_refused():
    """On a loaded machine the recorder's first take can come after a copy started (its own counter from
    1, the next samples' stamps): held, then taken in stamp order, the run's stream anchors the sequence
    and the copy's messages are refused, also when only one of the run's messages was held."""
    from space_stable_ins.nodes.provenance import StartHold
    for n_run_held in (1, 2, 150):
        s, hold = OwnStream(), StartHold(since=0.0)
        copy = [(seq, (200 + seq) * DT) for seq in range(1, 21)]
        for seq, ns in copy:
            hold.add(ns, seq, ("copy", seq, ns))
        assert not hold.two_counters and not hold.due(0.1, crowded=True) and hold.due(2.0, crowded=True)
        for seq in range(1, n_run_held + 1):
            hold.add(seq * DT, seq, ("run", seq, seq * DT))
        assert hold.two_counters and hold.due(0.0, crowded=True)
        held, step = hold.release()
        assert step == DT and [x[0] for x in held[:n_run_held]] == ["run"] * n_run_held
        s.seed_step("/ssins/imu", step)
        taken = [who for who, seq, ns in held if s.own("/ssins/imu", seq, ns)]
        taken += ["run" for seq in range(n_run_held + 1, 400) if s.own("/ssins/imu", seq, seq * DT)]
        assert taken == ["run"] * 399, n_run_held
        assert s.foreign["/ssins/imu"] == 20


def test_a_hold_of_one_stream_releases_it_in_order():
    """No second counter (the other publisher's messages never came): due when the topic is no longer
    crowded; the messages in their order."""
    from space_stable_ins.nodes.provenance import StartHold
    hold = StartHold(since=0.0)
    for seq in range(1, 6):
        hold.add(seq * DT, seq, seq)
    assert not hold.due(0.5, crowded=True) and hold.due(0.5, crowded=False)
    assert hold.release() == ([1, 2, 3, 4, 5], DT)


def test_held_start_passes_a_clean_stream_through_and_holds_a_crowded_one():
    """HeldStart (the recorder's and the mechanization's IMU callback): no other publisher at the first
    message, every message goes straight through; with one, the first messages wait and are taken in
    stamp order, the copy's then refused by the node's own check; poll(force=True) releases a hold."""
    from space_stable_ins.nodes.provenance import HeldStart
    for crowded in (False, True):
        s, taken = OwnStream(), []

        def take(data, info, s=s, taken=taken):
            if s.own("/ssins/imu", info["publication_sequence_number"], data):
                taken.append(data)
        held = HeldStart("/ssins/imu", take, lambda c=crowded: c, lambda s=s: s, stamp=lambda data: data)
        for seq in range(1, 21):                        # the copy first: its counter, stamps from sample 200
            held(DT * (200 + seq), {"publication_sequence_number": seq})
        assert (held.hold is not None) == crowded and len(taken) == (0 if crowded else 20)
        for seq in range(1, 301):
            held(DT * seq, {"publication_sequence_number": seq})
        if crowded:
            assert held.hold is None and taken == [DT * k for k in range(1, 301)]
            assert s.foreign["/ssins/imu"] == 20
        else:                                           # no hold: the copy anchored (what the hold prevents)
            assert taken[:20] == [DT * (200 + k) for k in range(1, 21)]
    s, taken = OwnStream(), []
    held = HeldStart("/t", lambda data, info: taken.append(data), lambda: True, lambda: s, stamp=lambda d: d)
    held(3 * DT, {"publication_sequence_number": 1})
    held.poll()
    assert held.hold is not None and taken == []
    held.poll(force=True)
    assert held.hold is None and taken == [3 * DT]
