"""udp_loopback: real processes exchange frames on loopback; parallel runs stay apart."""

import subprocess
import sys
import textwrap

import can
import pytest

pytestmark = pytest.mark.process

from abs_common.busopen import BusSpec, open_bus
from abs_common.errors import BusOpenError
from abs_common.loopback import UdpLoopbackBus, fresh_channel, parse_channel

SENDER = textwrap.dedent("""
    import sys, time, can
    bus = can.Bus(interface="udp_loopback", channel=sys.argv[1])
    time.sleep(0.3)
    for i in range(20):
        bus.send(can.Message(arbitration_id=0x100 + i, data=[i] * 8, is_extended_id=False))
    echo = bus.recv(timeout=5.0)
    print("echo", hex(echo.arbitration_id) if echo else None)
    bus.shutdown()
""")


def test_two_processes_exchange_frames(channel):
    # the peer opens the bus through python-can's entry point, like python -m can.viewer would
    with UdpLoopbackBus(channel=channel) as bus:
        peer = subprocess.Popen([sys.executable, "-c", SENDER, channel], stdout=subprocess.PIPE,
                                text=True)
        got = []
        while len(got) < 20:
            msg = bus.recv(timeout=5.0)
            assert msg is not None, f"only {len(got)} of 20 frames arrived"
            got.append(msg)
        bus.send(can.Message(arbitration_id=0x7AB, data=b"", is_extended_id=False))
        out, _ = peer.communicate(timeout=10)
    assert [m.arbitration_id for m in got] == [0x100 + i for i in range(20)]
    assert all(m.data == bytes([i] * 8) for i, m in enumerate(got))
    assert "echo 0x7ab" in out


def test_parallel_runs_do_not_hear_each_other():
    a_channel, b_channel = fresh_channel(), fresh_channel()
    group_a, port_a = parse_channel(a_channel)
    same_port_other_group = f"239.255.{port_a % 250}.9:{port_a}"   # same port, other group
    with UdpLoopbackBus(channel=a_channel) as a1, UdpLoopbackBus(channel=a_channel) as a2, \
            UdpLoopbackBus(channel=b_channel) as b, UdpLoopbackBus(channel=same_port_other_group) as c:
        a1.send(can.Message(arbitration_id=0x123, data=[1], is_extended_id=False))
        assert a2.recv(timeout=2.0).arbitration_id == 0x123
        assert b.recv(timeout=0.3) is None
        assert c.recv(timeout=0.3) is None


def test_a_node_does_not_hear_itself_unless_asked(channel):
    with UdpLoopbackBus(channel=channel) as quiet, \
            UdpLoopbackBus(channel=channel, receive_own_messages=True) as echo:
        quiet.send(can.Message(arbitration_id=0x1, data=[1], is_extended_id=False))
        assert quiet.recv(timeout=0.3) is None
        echo.send(can.Message(arbitration_id=0x2, data=[2], is_extended_id=False))
        seen = {echo.recv(timeout=1.0).arbitration_id, echo.recv(timeout=1.0).arbitration_id}
        assert seen == {0x1, 0x2}


def test_malformed_datagram_is_counted_and_dropped(channel):
    import socket
    group, port = parse_channel(channel)
    with UdpLoopbackBus(channel=channel) as bus, UdpLoopbackBus(channel=channel) as sender:
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        raw.sendto(b"\xc1 not msgpack", (group, port))
        raw.close()
        sender.send(can.Message(arbitration_id=0x55, data=[5], is_extended_id=False))
        assert bus.recv(timeout=2.0).arbitration_id == 0x55
        assert bus.malformed_datagrams == 1


def test_sockets_are_pinned_to_loopback(channel):
    import socket
    with UdpLoopbackBus(channel=channel) as bus:
        tx = bus._tx
        assert tx.getsockname()[0] == "127.0.0.1"
        assert socket.inet_ntoa(tx.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, 4)) == "127.0.0.1"
        assert tx.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL) == 0


@pytest.mark.parametrize("channel, fragment", [
    ("224.0.0.1", "outside 239.0.0.0/8"),
    ("vcan0", "not an IPv4 multicast group"),
    ("239.1.2.3:99", "outside 1024..65535"),
])
def test_bad_channel_is_one_clear_error(channel, fragment):
    with pytest.raises(BusOpenError) as info:
        open_bus(BusSpec("udp_loopback", channel))
    assert fragment in str(info.value) and "udp_loopback" in str(info.value)


def test_python_can_config_environment_is_honoured(monkeypatch, channel):
    monkeypatch.setenv("CAN_INTERFACE", "udp_loopback")
    monkeypatch.setenv("CAN_CHANNEL", channel)
    bus = open_bus(BusSpec())
    try:
        assert bus.channel_info == f"udp_loopback {channel}"
    finally:
        bus.shutdown()


@pytest.mark.parametrize("kind", ["data", "extended", "remote", "error", "empty"])
def test_a_frame_the_codec_builds_is_the_message_python_cans_constructor_builds(kind):
    from abs_common import codec
    # the codec sets a Message's fields directly (its constructor is Python, on every frame
    # sent); where python-can's Message has other fields, the constructor builds it
    assert codec._DIRECT, "python-can's Message fields changed: update codec._MESSAGE_FIELDS"
    data = b"" if kind == "empty" else bytes(range(1, 9))
    args = dict(arbitration_id=0x1ABCDE0 if kind == "extended" else 0x120, data=data, dlc=len(data),
                timestamp=12.5, is_extended_id=kind == "extended", is_rx=kind != "data",
                channel=0 if kind == "error" else None, is_error_frame=kind == "error",
                is_remote_frame=kind == "remote")
    built = codec.new_message(**args)
    expected = can.Message(**args, check=False)
    assert type(built) is can.Message
    for name in codec._MESSAGE_FIELDS:
        assert getattr(built, name) == getattr(expected, name), name
        assert type(getattr(built, name)) is type(getattr(expected, name)), name
    assert built.equals(expected) and repr(built) == repr(expected)
    shared = bytearray(data)
    assert codec.new_message(0x120, shared, len(shared)).data is not shared    # a copy, always
