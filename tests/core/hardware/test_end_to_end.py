"""End to end: simulator → pseudo-terminal → pyserial → reader thread → posture capture →
averaged angles → resection, the probe point within its uncertainty of the simulated truth;
a posture change commanded over the link; the cable pulled in the middle of a capture."""

import threading
import time

import numpy as np
import pytest
from scipy import stats

from core.capture import PostureCapture, average_sweeps
from core.geometry.rotations import rotvec_from_matrix
from core.hardware.transport import LinkGap, ReceiverLink, ReconnectPolicy, feed_capture
from core.scenes.seed000 import seed000_nest_postures, seed000_transmitter
from core.simulator.device import SimulatedDevice, demo_scene
from core.station.resection import resect

pytestmark = pytest.mark.slow

IDENTITY = ["transmitter", "receiver", "revolution", "t0", "t1", "t2", "t0_next", "flags"]
# Mahalanobis distance² of a 3-D error at 99.9 %: a correct covariance fails 1 in 1000.
CHI2_3 = stats.chi2.ppf(0.999, 3)


def probe_error(averaged, truth, array):
    """Error of the resected probe and its Mahalanobis distance² under the covariance that
    the capture's standard errors imply (the a-priori one: scaled by a variance factor
    estimated from 6 redundant angles, the distance would follow 3·F(3, 6), not χ²(3))."""
    assert averaged.usable.all()
    result = resect(seed000_transmitter(), array, averaged.angles, sigma=averaged.standard_errors)
    error = result.probe - truth
    covariance = result.covariance_apriori[3:, 3:]
    return error, float(error @ np.linalg.solve(covariance, error)), result


def test_probe_from_a_capture_over_a_real_pty_is_within_its_uncertainty():
    scene = demo_scene(1, 6, posture=1, dropout=0.02, gross_error_rate=0.002)
    with SimulatedDevice(scene, "pty", seed=11, speed=2.0, garbage_rate=0.05) as device:
        with ReceiverLink(device.url) as link:
            capture = PostureCapture(
                scene.receiver_ids, link.device_info.tick_hz, transmitter_id=0, duration_s=2.0
            )
            link.start_streaming()
            feed_capture(link, capture, timeout_s=10.0)
            link.stop_streaming()
            stats_ = link.statistics()
        sent = device.sent_events()
    assert capture.is_complete
    averaged = capture.result()
    nest = scene.world_from_array.translation
    error, distance2, result = probe_error(averaged, nest, scene.array)
    assert distance2 < CHI2_3
    # 10 ns of jitter at 9.7 m averaged over 2 s: the probe is good to well under a mm.
    assert np.linalg.norm(error) < 0.5
    assert np.all(result.probe_std < 0.5)
    # The garbage cost nothing, and what was averaged is what the device sent.
    assert stats_.frames_lost == 0
    assert stats_.bytes_skipped > 0
    captured = capture.events
    assert np.array_equal(captured[IDENTITY], sent[: len(captured)][IDENTITY])
    direct = average_sweeps(captured, 100e6, scene.receiver_ids)
    np.testing.assert_array_equal(direct.angles, averaged.angles)


def test_posture_commanded_over_the_link_is_measured():
    nest, postures = seed000_nest_postures()
    scene = demo_scene(1, 8, posture=0)
    with (
        SimulatedDevice(scene, "tcp", seed=12, speed=3.0) as device,
        ReceiverLink(device.url) as link,
    ):
        tick_hz = link.device_info.tick_hz
        link.start_streaming()
        for pose in (postures[0], postures[3]):
            ack = link.set_posture(rotvec_from_matrix(pose.rotation), pose.translation)
            capture = PostureCapture(scene.receiver_ids, tick_hz, duration_s=1.5)
            feed_capture(link, capture, timeout_s=10.0, since_ticks=ack.device_time)
            assert capture.events["t0"].min() >= ack.device_time
            _, distance2, result = probe_error(capture.result(), nest, scene.array)
            assert distance2 < CHI2_3
            # The array's orientation is that of the commanded posture too.
            relative = result.rotation @ pose.rotation.T
            assert np.linalg.norm(rotvec_from_matrix(relative)) < 1e-3


@pytest.mark.parametrize("endpoint", ["pty", "tcp"])
def test_cable_pulled_in_the_middle_of_a_capture_loses_nothing_received(endpoint):
    scene = demo_scene(1, 6, posture=2)
    retry = ReconnectPolicy(initial_s=0.02, factor=2.0, max_s=0.2)
    with SimulatedDevice(scene, endpoint, seed=13, speed=2.0) as device:
        link = ReceiverLink(device.url, reconnect=retry).open()
        capture = PostureCapture(scene.receiver_ids, link.device_info.tick_hz, duration_s=3.0)
        link.start_streaming()
        pulled = {}

        def pull():
            pulled["host_time"] = time.time()
            pulled["sim_s"] = device.now_s()
            device.pull_cable(0.5)

        timer = threading.Timer(0.6, pull)
        timer.start()
        others = feed_capture(link, capture, timeout_s=15.0)
        timer.join()
        link.stop_streaming()
        statistics = link.statistics()
        link.close()
        sent = device.sent_events()
    gaps = [item for item in others if isinstance(item, LinkGap)]
    assert len(gaps) == 1
    assert statistics.reconnects == 1
    # The capture knows where the hole is ...
    assert capture.noted_gaps == ((gaps[0].start, gaps[0].end),)
    assert gaps[0].start <= pulled["host_time"] + 0.05 < gaps[0].end
    averaged = capture.result()
    assert (gaps[0].start, gaps[0].end) in averaged.gaps
    # ... and kept everything: the events are the device's, in order, from before the pull
    # and after the reconnection (the device's FIFO held what it produced meanwhile).
    captured = capture.events
    assert captured["host_time"].min() < gaps[0].start
    assert captured["host_time"].max() > gaps[0].end
    keys = [tuple(k) for k in sent[IDENTITY].tolist()]
    position = {key: k for k, key in enumerate(keys)}
    indices = np.array([position[tuple(k)] for k in captured[IDENTITY].tolist()])
    assert np.all(np.diff(indices) > 0)
    missing = np.setdiff1d(np.arange(indices.max() + 1), indices)
    if endpoint == "tcp":
        assert missing.size == 0  # TCP delivers what was in flight before it closes
    elif missing.size:
        # Over a pty, bytes still in the kernel's buffer when the master closes are gone:
        # one contiguous run, handed over just before the pull (within 0.5 s of real time,
        # however slowly a loaded machine lets the reader thread run).
        assert np.all(np.diff(missing) == 1)
        handed = sent["host_time"][missing]
        assert np.all((handed <= pulled["sim_s"] + 0.1) & (handed > pulled["sim_s"] - 1.0))
    # The averaged angles survive the hole.
    _, distance2, _ = probe_error(averaged, scene.world_from_array.translation, scene.array)
    assert distance2 < CHI2_3
