"""What every suite shares: in CI (the environment variable CI set, as `.ci/run` runs), a skipped test is a
failure, because `.ci/run` installs every extra and a browser: a test that cannot run there is a broken
test or a missing install step, never something to pass over in silence."""

from __future__ import annotations

import os

import pytest

IN_CI = bool(os.environ.get("CI"))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if IN_CI and report.skipped and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = f"skipped in CI, where every extra is installed: {reason}"
