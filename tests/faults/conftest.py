import pytest

from tests.procs import Procs


@pytest.fixture()
def procs(tmp_path):
    group = Procs(tmp_path / "logs")
    yield group
    group.close()
