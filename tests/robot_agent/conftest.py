import pytest

from robot_agent.emulators.launcher import EmulatorProcess


@pytest.fixture(scope="module")
def emulators():
    """All emulators in one subprocess (the SDK's busy-wait would starve in-process threads)."""
    emu = EmulatorProcess(stuck_window_s=0.3, actuator_speed_mm_s=20.0)
    yield emu
    emu.stop()
