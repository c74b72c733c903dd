"""The ROS station's master watchdog (station.ros._MasterWatchdog) against a stand-in master: an
XML-RPC server on loopback whose getPid answers after a set delay. A slow answer on a loaded
machine is not a fault; a master that stops answering for master_timeout_s, or whose port is
closed (it died), is one, named."""

import threading
import time
import xmlrpc.server

import pytest

from kiip_drake.station.ros import RosStationConfig, _MasterWatchdog


class StandInMaster:
    def __init__(self):
        self.delay_s = 0.0
        self.server = xmlrpc.server.SimpleXMLRPCServer(("127.0.0.1", 0), logRequests=False)
        self.server.register_function(self.get_pid, "getPid")
        self.uri = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def get_pid(self, caller):
        time.sleep(self.delay_s)
        return 1, "", 4242

    def close(self):
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def master(monkeypatch):
    m = StandInMaster()
    monkeypatch.setenv("ROS_MASTER_URI", m.uri)
    yield m
    m.close()


def wait_for_error(dog, within_s):
    deadline = time.monotonic() + within_s
    while not dog.error and time.monotonic() < deadline:
        time.sleep(0.02)
    return dog.error


def test_answers_slower_than_the_check_period_are_not_a_fault(master):
    master.delay_s = 0.3            # each answer takes 6 check periods
    dog = _MasterWatchdog(period_s=0.05, timeout_s=1.0)
    try:
        assert wait_for_error(dog, 2.0) == ""
    finally:
        dog.stop()


def test_a_master_silent_for_the_timeout_is_a_named_fault(master):
    dog = _MasterWatchdog(period_s=0.05, timeout_s=0.5)
    try:
        time.sleep(0.3)
        assert dog.error == ""
        master.delay_s = 5.0        # hangs: no answer within the timeout
        started = time.monotonic()
        error = wait_for_error(dog, 3.0)
        assert 0.4 < time.monotonic() - started < 2.0, error
        assert error.startswith(f"the ROS master at {master.uri} stopped answering (Timeout")
        assert "master_timeout_s = 0.5); roscore died?" in error
    finally:
        dog.stop()


def test_a_closed_master_port_is_a_fault_at_once(master):
    dog = _MasterWatchdog(period_s=0.05, timeout_s=10.0)
    try:
        time.sleep(0.2)
        master.close()
        started = time.monotonic()
        error = wait_for_error(dog, 3.0)
        assert time.monotonic() - started < 1.0, error
        assert "(ConnectionRefusedError" in error and "roscore died?" in error
    finally:
        dog.stop()


def test_a_timeout_shorter_than_the_check_period_is_refused_by_name():
    with pytest.raises(ValueError, match=r"master_timeout_s=0.2 must be in "
                                         r"\[master_check_period_s=0.5, 60\] s"):
        RosStationConfig(master_timeout_s=0.2).validate()
