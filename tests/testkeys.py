"""The test key: RFC 4493's AES-128 key. Never a vehicle's (the harness makes one per run)."""

TEST_KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")


def synchronise(node, trip: int = 0, now_s: float = 0.0) -> None:
    """Take an ECU node through the freshness handshake (abs_common.freshness) with a master
    at ``trip``: its FreshnessRequest, the master's answer bound to its nonce."""
    from abs_common.freshness import join
    node.fvm.poll(now_s)                       # the request, with a fresh nonce
    reply = node.codec.encode("FreshnessSync", {"Reply": 1, "TripCounter": trip},
                              join(trip, node.fvm.nonce))
    node.handle(reply, now_s)
    assert node.fvm.trip == trip
