"""The test key: RFC 4493's AES-128 key. Never a vehicle's (the harness makes one per run)."""

TEST_KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")


def synchronise(node, trip: int = 0, now_s: float = 0.0) -> None:
    """Take an ECU node through the freshness handshake with a master at ``trip``."""
    from abs_common.freshness import synchronise as handshake
    handshake(node, trip, now_s)
    assert node.fvm.trip == trip
