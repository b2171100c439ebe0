"""The test key: RFC 4493's AES-128 key. Never a vehicle's (the harness makes one per run)."""

TEST_KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")
