import pytest

from testbed.launcher import EmulatorProcess

# The reply allowance on the emulated bus: these machines are shared and often loaded, and a
# busy-waiting SDK plus an emulator process can miss the SDK's default 34 ms window.
TEST_LATENCY_TIMER_MS = 100.0


@pytest.fixture(scope="module")
def emulators():
    """All emulators in one subprocess (the SDK's busy-wait would starve in-process threads)."""
    emu = EmulatorProcess(stuck_window_s=0.3, actuator_speed_mm_s=20.0)
    yield emu
    emu.stop()


@pytest.fixture(autouse=True)
def patient_sdk(monkeypatch):
    """The same allowance for tests that drive dynamixel-sdk's own PortHandler directly."""
    import dynamixel_sdk.port_handler

    monkeypatch.setattr(dynamixel_sdk.port_handler, "LATENCY_TIMER", TEST_LATENCY_TIMER_MS)
