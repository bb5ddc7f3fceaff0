"""blimp.zenoh_session.in_order: two subscribers of one process see one session's samples in their order."""

from __future__ import annotations

import pytest
import zenoh
from conftest import wait_for

from blimp.zenoh_session import in_order, open_session
from stack.launcher import free_port

pytestmark = pytest.mark.e2e


def test_in_order_hands_two_subscribers_their_samples_in_arrival_order() -> None:
    # zenoh-python's default runs each subscriber's callback in a thread of its own, so samples published in
    # order on two topics reached a shared queue in either order (issue 15: an arm order after its tick's force
    # setpoint at the bridge, the vehicle's armed report after the IMU sample ending the period at the station)
    endpoint = f"tcp/127.0.0.1:{free_port('tcp')}"
    router = open_session("router", (), (endpoint,))
    sub = open_session("client", (endpoint,))
    pub = open_session("client", (endpoint,))
    got: list[int] = []
    try:
        subs = [sub.declare_subscriber(f"order/{k}", in_order(lambda s: got.append(int(s.payload.to_bytes()))))
                for k in "ab"]
        # blocking congestion control: under load (the full suite) the default drops samples (3241 of 4000
        # arrived once), and this test is about their order, not about a burst the network may shed
        pubs = [pub.declare_publisher(f"order/{k}", congestion_control=zenoh.CongestionControl.BLOCK) for k in "ab"]
        wait_for(lambda: all(p.matching_status.matching for p in pubs), 10.0, "both subscriptions at the router")
        n = 4000
        for i in range(n):
            pubs[i % 2].put(str(i))
        wait_for(lambda: len(got) >= n, 10.0, f"{n} samples", poll_s=0.05)
        assert got == list(range(n))
        for s in subs:
            s.undeclare()
    finally:
        for session in (pub, sub, router):
            session.close()
