"""SecOC building blocks: AES-CMAC against RFC 4493, the MAC's input and truncation, keys,
freshness reconstruction, and the freshness file that survives a kill."""

import os
import signal
import subprocess
import sys

import pytest
from hypothesis import given, strategies as st

from abs_common import secoc
from abs_common.errors import ConfigError
from testkeys import TEST_KEY

RFC4493 = [  # (message, AES-CMAC) for the key 2b7e1516 28aed2a6 abf71588 09cf4f3c
    ("", "bb1d6929e95937287fa37d129b756746"),
    ("6bc1bee22e409f96e93d7e117393172a", "070a16b46b4d4144f79bdd9dd04a287c"),
    ("6bc1bee22e409f96e93d7e117393172aae2d8a571e03ac9c9eb76fac45af8e5130c81c46a35ce411",
     "dfa66747de9ae63030ca32611497c827"),
    ("6bc1bee22e409f96e93d7e117393172aae2d8a571e03ac9c9eb76fac45af8e51"
     "30c81c46a35ce411e5fbc1191a0a52eff69f2445df4f9b17ad2b417be66c3710",
     "51f0bebf7e3b9d92fc49741779363cfe"),
]


@pytest.mark.parametrize("message, tag", RFC4493)
def test_aes_cmac_matches_rfc4493(message, tag):
    assert secoc.Authenticator(TEST_KEY).cmac(bytes.fromhex(message)).hex() == tag


def test_the_mac_is_the_truncated_cmac_of_data_id_pdu_and_full_freshness():
    auth = secoc.Authenticator(TEST_KEY)
    pdu = bytes.fromhex("0342a10011")
    full = auth.cmac(bytes.fromhex("1110") + pdu + (123456789).to_bytes(8, "big"))
    assert auth.mac(0x1110, pdu, 123456789, 3) == full[:3]          # most significant bits
    assert auth.verify(0x1110, pdu, 123456789, full[:3])
    assert not auth.verify(0x1111, pdu, 123456789, full[:3])        # another frame's data ID
    assert not auth.verify(0x1110, pdu, 123456789 + 15, full[:3])   # same truncated FV, other FV
    assert not auth.verify(0x1110, pdu[:-1] + b"\x10", 123456789, full[:3])


def test_keys_are_16_bytes():
    with pytest.raises(ConfigError, match="AES-128 needs 16"):
        secoc.Authenticator(b"short")
    assert secoc.Authenticator(secoc.NO_AUTH_KEY).public
    assert not secoc.Authenticator(TEST_KEY).public
    assert secoc.Authenticator(TEST_KEY).fingerprint == "d4a8e061a00741d3"   # names the key, never shows it
    assert secoc.Authenticator(TEST_KEY).fingerprint != secoc.Authenticator(bytes(range(16))).fingerprint


@pytest.mark.parametrize("text", [TEST_KEY.hex().encode(), b"  " + TEST_KEY.hex().upper().encode() + b"\n",
                                  TEST_KEY])
def test_a_key_is_hex_or_raw(text):
    assert secoc.parse_key(text, "k") == TEST_KEY


@pytest.mark.parametrize("text", [b"", b"00" * 15, b"00" * 17, b"zz" * 16, "é".encode() * 16, b"1" * 15,
                                  b"\xff" * 17, b"0" * 31])
def test_a_bad_key_is_one_line_naming_it(text):
    with pytest.raises(ConfigError, match="^KEYNAME: not an AES-128 key"):
        secoc.parse_key(text, "KEYNAME")


def test_key_sources_in_order_and_the_error_names_every_way(tmp_path):
    path = tmp_path / "k"
    path.write_text(TEST_KEY.hex())
    other = bytes(range(16))
    env = {secoc.KEY_ENV: other.hex(), secoc.KEY_FILE_ENV: "/nonexistent"}
    assert secoc.load_key(str(path), environ=env) == TEST_KEY          # the flag first
    assert secoc.load_key(None, environ=env) == other                  # then the variable
    assert secoc.load_key(None, environ={secoc.KEY_FILE_ENV: str(path)}) == TEST_KEY
    assert secoc.load_key(None, no_auth=True, environ=env) == secoc.NO_AUTH_KEY
    with pytest.raises(ConfigError) as info:
        secoc.load_key(None, environ={})
    assert str(info.value) == ("no SecOC key: set ABS_SECOC_KEY (32 hex digits) or ABS_SECOC_KEY_FILE, "
                               "pass --key-file FILE, or run unauthenticated with --no-auth")
    with pytest.raises(ConfigError, match="^ABS_SECOC_KEY: not an AES-128 key"):
        secoc.load_key(None, environ={secoc.KEY_ENV: "beef"})
    path.write_text("beef")
    with pytest.raises(ConfigError, match=f"^--key-file {path}: not an AES-128 key"):
        secoc.load_key(str(path), environ={})
    path.write_text(" " * 224 + TEST_KEY.hex())                   # 256 bytes: read whole
    assert secoc.load_key(str(path), environ={}) == TEST_KEY
    path.write_text(" " * 225 + TEST_KEY.hex())                   # only 256 bytes are read
    with pytest.raises(ConfigError, match="not an AES-128 key"):
        secoc.load_key(str(path), environ={})
    with pytest.raises(ConfigError, match="^--key-file /nonexistent/k: No such file"):
        secoc.load_key("/nonexistent/k", environ={})
    with pytest.raises(ConfigError, match=f"^{secoc.KEY_FILE_ENV} /nonexistent:"):
        secoc.load_key(None, environ={secoc.KEY_FILE_ENV: "/nonexistent"})


def test_new_keys_differ():
    assert len({secoc.new_key() for _ in range(20)}) == 20


@given(st.integers(0, 2**40), st.sampled_from([15, 240, 15 << 16]), st.integers(-7, 7))
def test_the_nearest_value_is_the_one_sent(fv, modulus, offset):
    reference = max(0, fv + offset * (modulus // 15))
    if abs(fv - reference) <= modulus // 2:
        assert secoc.nearest(fv % modulus, modulus, reference) == fv


def test_nearest_window_edges():
    assert secoc.nearest(7, 15, 0) == 7 and secoc.nearest(8, 15, 0) == -7
    assert secoc.nearest(120, 240, 0) == 120 and secoc.nearest(121, 240, 0) == -119   # (-m/2, m/2]
    assert secoc.nearest(3, 15, 100) == 93 and secoc.nearest(3, 15, 1000) == 993


def test_the_freshness_file_keeps_values_per_key(tmp_path):
    path = tmp_path / "sub" / "dir" / "ecu.fv"
    store = secoc.FreshnessStore(path, ("tx", "WheelSpeed"), "a" * 16)
    assert path.stat().st_size == 32 + 2 * 8 and path.stat().st_mode & 0o777 == 0o600
    assert path.read_bytes()[:24] == b"ABSFV002" + b"a" * 16
    assert store.get("tx") == 0 and store.get("WheelSpeed") == 0
    store.set("tx", 2**64 - 2)                                         # unsigned 64-bit
    assert store.get("tx") == 2**64 - 2
    store.set("tx", 2**40 + 5)
    store.set("WheelSpeed", 17)
    with pytest.raises(ConfigError, match="in use by another node"):
        secoc.FreshnessStore(path, ("tx", "WheelSpeed"), "a" * 16)
    store.close()
    store.close()                                                      # idempotent
    again = secoc.FreshnessStore(path, ("tx", "WheelSpeed"), "a" * 16)
    assert (again.get("tx"), again.get("WheelSpeed")) == (2**40 + 5, 17)
    again.close()
    other_key = secoc.FreshnessStore(path, ("tx", "WheelSpeed"), "b" * 16)
    assert other_key.get("tx") == 0                                    # a new key starts at 0
    other_key.close()
    resized = secoc.FreshnessStore(path, ("tx",), "b" * 16)
    assert resized.get("tx") == 0
    resized.close()
    with pytest.raises(ConfigError) as info:
        secoc.FreshnessStore(path / "x", ("tx",), "a" * 16)
    assert str(info.value) == f"--secoc-state {path / 'x'}: File exists"
    short = secoc.FreshnessStore(tmp_path / "short.fv", ("tx",), "ab")
    short.set("tx", 7)
    short.close()
    assert (tmp_path / "short.fv").read_bytes()[:24] == b"ABSFV002ab" + b"0" * 14
    long = secoc.FreshnessStore(tmp_path / "short.fv", ("tx",), "ab" + "c" * 30)   # first 16 kept
    long.set("tx", 8)
    long.close()
    again = secoc.FreshnessStore(tmp_path / "short.fv", ("tx",), "ab" + "c" * 30)
    assert again.get("tx") == 8
    again.close()


def test_the_freshness_file_survives_a_kill(tmp_path):
    path = tmp_path / "fv"
    code = ("import os, signal; from abs_common.secoc import FreshnessStore; "
            f"s = FreshnessStore({str(path)!r}, ('tx',), 'c' * 16); s.set('tx', 4242); "
            "os.kill(os.getpid(), signal.SIGKILL)")
    proc = subprocess.run([sys.executable, "-c", code])
    assert proc.returncode == -signal.SIGKILL
    store = secoc.FreshnessStore(path, ("tx",), "c" * 16)
    assert store.get("tx") == 4242
    store.close()


def test_the_default_state_path_is_per_key_and_node(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))
    assert secoc.default_state_path("abc", "ecu") == tmp_path / "abs-sim" / "abc.ecu.fv"
    monkeypatch.delenv("XDG_STATE_HOME")
    assert secoc.default_state_path("abc", "plant").parts[-4:] == (".local", "state", "abs-sim", "abc.plant.fv")
    assert os.path.isabs(secoc.default_state_path("abc", "plant"))


def test_the_command_line_gives_the_key_and_a_store_of_its_own(tmp_path, monkeypatch):
    import argparse
    from abs_common.cli import add_auth_arguments, auth_from_args
    parser = argparse.ArgumentParser()
    add_auth_arguments(parser)
    monkeypatch.setenv(secoc.KEY_ENV, TEST_KEY.hex())
    ns = parser.parse_args(["--secoc-state", str(tmp_path / "n.fv")])
    key, store = auth_from_args(ns, "ecu", ("tx",))
    assert key == TEST_KEY and store.path == tmp_path / "n.fv"
    store.close()
    (tmp_path / "k").write_bytes(bytes(range(16)))
    key, store = auth_from_args(parser.parse_args(["--key-file", str(tmp_path / "k"), "--secoc-state",
                                                   str(tmp_path / "n.fv")]), "ecu", ("tx",))
    assert key == bytes(range(16))
    store.set("tx", 9)
    store.close()
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))
    key, store = auth_from_args(parser.parse_args(["--no-auth"]), "plant", ("tx",))
    assert key == secoc.NO_AUTH_KEY
    assert store.path == tmp_path / "abs-sim" / f"{secoc.Authenticator(key).fingerprint}.plant.fv"
    store.close()


@pytest.mark.parametrize("node", ["ecu", "abs_bench.plant"])
def test_a_node_without_a_key_is_one_line_and_exit_2(node, monkeypatch):
    monkeypatch.delenv(secoc.KEY_ENV)
    proc = subprocess.run([sys.executable, "-m", node, "--channel", "239.1.1.1:5000"],
                          capture_output=True, text=True, timeout=60)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "no SecOC key" in lines[0]
    assert "ABS_SECOC_KEY" in lines[0] and "--key-file" in lines[0]


def test_an_optional_key_is_none_only_when_none_is_configured(tmp_path):
    assert secoc.optional_key(None, environ={}) is None
    assert secoc.optional_key(None, environ={secoc.KEY_ENV: TEST_KEY.hex()}) == TEST_KEY
    (tmp_path / "k").write_text(TEST_KEY.hex())
    assert secoc.optional_key(None, environ={secoc.KEY_FILE_ENV: str(tmp_path / "k")}) == TEST_KEY
    with pytest.raises(ConfigError, match="^ABS_SECOC_KEY: not an AES-128 key"):
        secoc.optional_key(None, environ={secoc.KEY_ENV: "beef"})     # a bad key is not "none"
    with pytest.raises(ConfigError, match="^--key-file"):
        secoc.optional_key(str(tmp_path / "missing"), environ={})
