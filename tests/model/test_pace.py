"""The learner's yield gate (model/pace.py): only the bound thread waits, and never past the close's bound."""
import threading
import time

from tracker_lite.model.pace import Gate


def _time_point(gate: Gate, since: float | None = None) -> float:
    """Seconds a bound thread spends in point(); from `since` (a perf_counter time) if given, so a
    thread that starts late on a busy host is not counted as one that waited less."""
    out = []

    def run():
        t0 = time.perf_counter() if since is None else since
        gate.point()
        out.append(time.perf_counter() - t0)
    t = threading.Thread(target=run)
    gate.bind(t)
    t.start()
    t.join()
    return out[0]


def test_open_gate_and_unbound_threads_pass():
    gate = Gate()
    assert _time_point(gate) < 0.5 and gate.waits == 0      # loose bounds: a busy host delays threads,
    gate.close(1.0)                                         # the waits count is what tells
    gate.bind(None)
    t0 = time.perf_counter()
    gate.point()                                   # this thread is not bound
    assert time.perf_counter() - t0 < 0.5 and gate.waits == 0


def test_closed_gate_holds_the_bound_thread_until_opened():
    gate = Gate()
    gate.close(5.0)
    t0 = time.perf_counter()
    threading.Timer(0.05, gate.open).start()
    assert 0.045 < _time_point(gate, since=t0) < 2.0
    assert gate.waits == 1


def test_a_gate_left_closed_opens_by_itself():
    gate = Gate()
    t0 = time.perf_counter()
    gate.close(0.05)
    assert 0.045 < _time_point(gate, since=t0) < 1.0
    assert _time_point(gate) < 0.5 and gate.waits == 1      # past its bound: closed, but nobody waits
