"""Credit flow control between a publisher gate and a consumer acker (real zenoh, loopback)."""

from __future__ import annotations

import threading
import time

import pytest

from services.common.flow import Acker, CreditGate
from services.common.transport import TransportConfig, free_port, open_session


def _wait(cond, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return False


@pytest.mark.timeout(30)
def test_window_and_acks() -> None:
    hub = f"tcp/127.0.0.1:{free_port()}"
    a = open_session(TransportConfig(listen=(hub,)))
    b = open_session(TransportConfig(connect=(hub,), listen=("tcp/127.0.0.1:0",)))
    stop = threading.Event()
    gate = CreditGate(a, "t", "cam0", "tracks", "pub1", window=2)
    acker = Acker(b, "t", "cam0", "tracks", "sink1", "sink")
    try:
        assert gate.has_credit(0) and not gate.has_credit(0, need_consumer=True)
        # the first announce may go out before the gate's subscription is known: the
        # heartbeat repeats it (as every service's main loop does)
        assert _wait(lambda: acker.announce() or gate.consumers() != {})
        assert gate.wait_consumers(1, 5.0, stop)
        assert gate.consumers() == {"sink1": -1}
        for seq in range(3):  # window 2 beyond ack -1: seqs 0, 1 and... only up to 1
            gate.sent(seq)
        assert gate.has_credit(1) and not gate.has_credit(2)
        acker.ack("pub1", 1, 10)
        assert _wait(lambda: gate.has_credit(3))
        assert not gate.has_credit(4)
        assert not gate.wait_acked(2, 0.2)
        acker.ack("pub1", 2, 15, done=True)
        assert gate.wait_acked(2, 5.0)
        acker.ack("other-publisher", 99, 1)  # acks for another publisher do not count
        time.sleep(0.2)
        assert gate.consumers()["sink1"] == 2
        assert gate.wait_credit(3, stop) < 1.0
    finally:
        acker.close()
        gate.close()
        b.close()
        a.close()
