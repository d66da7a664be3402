"""Motion-capture sources: NatNet against the loopback emulator, Zenoh against a real session."""

import json
import time

import pytest

from robot_agent.devices.mocap.sources import NatNetSource, ZenohPoseSource, pose_from_6d

pytestmark = pytest.mark.timeout(60)


def wait(cond, timeout_s=2.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return False


@pytest.fixture
def natnet(emulators):
    emulators.inject("mocap", "clear")
    src = NatNetSource.from_endpoint(emulators.paths["mocap"], rigid_body_id=1)
    src.start()
    yield src
    src.stop()
    emulators.inject("mocap", "clear")


def test_natnet_pose_arrives_fresh(natnet, emulators):
    assert emulators.paths["mocap"].startswith("udp/127.0.0.1:")
    assert wait(lambda: natnet.latest() is not None)
    pose = natnet.latest()
    assert pose.position_m[2] == pytest.approx(0.45) and pose.quaternion == (1.0, 0.0, 0.0, 0.0)
    assert natnet.server_name == "Motive" and natnet.natnet_version[:2] == (3, 1)
    assert not natnet.is_stale()


def test_natnet_dropout_makes_the_pose_stale_then_fresh(natnet, emulators):
    assert wait(lambda: natnet.latest() is not None)
    emulators.inject("mocap", "dropout", duration_s=0.5)
    assert wait(lambda: natnet.is_stale(), 1.0)
    assert wait(lambda: not natnet.is_stale(), 2.0)


def test_natnet_tracking_lost_frames_do_not_refresh_the_pose(natnet, emulators):
    assert wait(lambda: natnet.latest() is not None)
    emulators.inject("mocap", "tracking_lost")
    assert wait(lambda: natnet.is_stale(), 1.0)
    assert natnet.invalid_frames > 0


def test_natnet_garbage_is_counted(natnet, emulators):
    assert wait(lambda: natnet.latest() is not None)
    emulators.inject("mocap", "garbage")
    assert wait(lambda: natnet.decode_errors >= 1)
    assert wait(lambda: not natnet.is_stale())


def test_natnet_wrong_body_id_never_gives_a_pose(emulators):
    src = NatNetSource.from_endpoint(emulators.paths["mocap"], rigid_body_id=9)
    src.start()
    try:
        assert wait(lambda: src.frames == 0 and src.server_name is not None)
        time.sleep(0.1)
        assert src.latest() is None and src.is_stale()
    finally:
        src.stop()


def test_bad_endpoint_refused():
    with pytest.raises(ValueError, match="udp/HOST:PORT"):
        NatNetSource.from_endpoint("udp/nowhere")


def test_zenoh_pose_source_over_a_real_session():
    import zenoh

    from common import messages

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    session = zenoh.open(conf)
    try:
        src = ZenohPoseSource(session, "test/mocap/robot")
        src.start()
        pub = session.declare_publisher("test/mocap/robot")
        msg = messages.PoseTelemetry(t=1.0, position=[1.0, 2.0, 0.5], quaternion=[1.0, 0.0, 0.0, 0.0])
        assert wait(lambda: (pub.put(messages.encode(msg), encoding=messages.encoding_for(messages.PoseTelemetry))
                             or src.latest() is not None))
        assert src.latest().position_m == (1.0, 2.0, 0.5)
        pub.put(b"not a pose")
        assert wait(lambda: src.decode_errors >= 1)
        src.stop()
    finally:
        session.close()


def test_qualisys_6d_conversion():
    import math

    p = pose_from_6d(0.0, (1000.0, 0.0, 500.0), [1, 0, 0, 0, 1, 0, 0, 0, 1])
    assert p.position_m == (1.0, 0.0, 0.5) and p.quaternion == pytest.approx((1, 0, 0, 0))
    # 90 degrees about z, column-major
    q = pose_from_6d(0.0, (0, 0, 0), [0, 1, 0, -1, 0, 0, 0, 0, 1]).quaternion
    assert q == pytest.approx((math.sqrt(0.5), 0, 0, math.sqrt(0.5)))
    assert not pose_from_6d(0.0, (math.nan, 0, 0), [1, 0, 0, 0, 1, 0, 0, 0, 1]).valid
