"""Deferred events of the swarm's event queue: an event whose seq is taken at scheduling and
that is pushed later runs where an event pushed at once would, and one dropped unpushed is
counted as the no-op event it would have been, in the run that reaches its time."""

from testbed.swarm.events import EventQueue


def _run(defer: bool) -> tuple[list, int]:
    """Events a, x, b at 10 ns scheduled in that order, x pushed at once or deferred (its seq
    taken in its place, pushed by an event at 5 ns); the order they ran and the event count
    less the pusher."""
    q, out = EventQueue(), []

    def f(now, tag):
        out.append((now, tag))

    q.push(10, f, ("a",))
    if defer:
        seq = q.take_seq()
        q.push(5, lambda now: q.push_keyed(10, seq, f, ("x",)), ())
    else:
        q.push(10, f, ("x",))
    q.push(10, f, ("b",))  # same ns, scheduled after: runs after x
    q.run(100)
    return out, q.events - defer


def test_a_deferred_event_runs_where_an_immediate_one_would():
    assert _run(False) == _run(True) == ([(10, "a"), (10, "x"), (10, "b")], 3)


def test_unpushed_events_are_counted_in_the_run_that_reaches_them():
    q = EventQueue()
    q.push(1, lambda now: (q.count_unrun(5), q.count_unrun(50)), ())
    q.count_unrun(30)  # dropped before any run
    q.run(20)
    assert q.events == 2  # the pusher and the one at 5
    q.run(40)
    assert q.events == 3  # the one at 30
    q.run(60)
    assert q.events == 4  # the one at 50
