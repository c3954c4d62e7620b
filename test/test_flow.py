"""Flow control without DDS (nodes/flow.py): credit window, sample queues, realtime pacing, gaps."""

import pytest

from space_stable_ins.nodes import flow


def test_credit_window_holds_sample_k_until_every_consumer_acked_k_minus_window():
    w = flow.CreditWindow(["a", "b"], window=3)
    assert w.silent() == ["a", "b"]
    w.ack("a", -1, 0)
    assert w.silent() == ["b"]
    w.start()
    assert w.silent() == [] and w.allows(2) and not w.allows(3)
    assert w.ack("a", 0, published=3) is None and not w.allows(3)
    w.ack("b", 0, published=3)
    assert w.allows(3) and not w.allows(4) and w.laggers(4) == ["a", "b"]
    # an ack ahead of what was published is not the run's own: refused, the window does not move
    assert "ahead of the published samples" in w.ack("a", 10, published=4)
    assert w.acked["a"] == 0 and w.refused_acks == 1
    assert "not a consumer" in w.ack("intruder", 1, published=4) and w.unknown_acks == 1
    w.ack("a", 2, 4)
    w.ack("a", 1, 4)                           # late, older acks never move the window back
    assert w.acked["a"] == 2 and w.not_acked(2) == ["b"]


def test_sample_queue_lockstep_and_realtime():
    q = flow.SampleQueue(lag=2)
    assert not q.blocks(0) and not q.blocks(1) and q.blocks(2)      # sample 2 needs the value of sample 0
    q.put(0, "c0", next_k=2)
    assert not q.blocks(2) and q.take(2) == "c0"
    q.put(2, "c2", next_k=3)                   # the value of sample 1 never came, a later one did
    assert not q.blocks(3) and q.take(3) is None and q.missing == 1
    assert q.take(4) == "c2" and q.latest == "c2"
    rt = flow.SampleQueue(lag=2, keep=False)   # realtime: only the newest value is kept
    for j in range(100):
        rt.put(j, j, next_k=j + 1)
    assert rt.values == {} and rt.latest == 99


def test_realtime_pacer_schedule_and_lateness_with_a_fake_clock():
    now = [100.0]
    p = flow.RealtimePacer(dt=0.005, real_time_factor=2.0, spin_s=0.0, quiet_s=0.0, clock=lambda: now[0],
                           sleep=lambda s: now.__setitem__(0, now[0] + s))
    p.start()
    assert p.due(0) == 100.0 and p.due(10) == pytest.approx(100.025)     # k dt / rtf

    def wait(seconds):
        now[0] += seconds

    p.sleep_until_due(4, wait)
    assert now[0] == pytest.approx(p.due(4))
    assert p.published(4) == pytest.approx(0.0)
    now[0] = p.due(5) + 0.0005
    p.published(5)
    now[0] = p.due(6) + 0.004                 # later than one period (2.5 ms): a deadline miss
    p.published(6)
    st = p.stats
    assert st.n == 3 and st.within == 2 and st.misses == 1
    assert st.share_within == pytest.approx(2 / 3) and st.worst_s == pytest.approx(0.004)
    assert st.values()["lateness_worst_ms"] == pytest.approx(4.0)
    with pytest.raises(ValueError, match="real_time_factor"):
        flow.RealtimePacer(0.005, 0.0)


def test_stamp_gaps_count_missed_samples():
    g = flow.StampGaps()
    assert [g.see(k) for k in (0, 1, 2, 5, 6, 10)] == [0, 0, 0, 2, 0, 3]
    assert g.missed == 5 and g.gaps == 2
