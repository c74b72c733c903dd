"""Suite-wide rules. In CI (CI set in the environment) a skipped test is a failure: every
dependency is installed by .ci/run, so a skip there means an install step is missing."""

import os

import pytest


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if os.environ.get("CI") and report.skipped and not hasattr(report, "wasxfail"):
        report.outcome = "failed"
        report.longrepr = f"skipped in CI, where nothing may be skipped: {report.longrepr}"


# The test files that run whole pile episodes, notebooks or browsers, longest first (per-file
# wall seconds, about 290, 214, 149, 130, 115, 104 and 80, summed from the `--durations` table of
# a fresh-clone .ci/run on 2026-12-22). `--dist loadfile` hands files to the two workers in collection order,
# and alphabetically the visual files came last: the last 2% of the tests then took 5 of the 15
# minutes with one worker idle. Handed out first, the long files run side by side and the
# short ones fill in after them (longest-processing-time-first). Only the order changes.
LONG_FILES = ("test_hardware_task_ros.py", "test_visual_notebook.py", "test_pile_episode.py",
              "test_hardware_task_lcm.py", "test_pile_episode_disturbances.py",
              "test_visual_browser.py", "test_visual_episode.py")


def file_rank(item) -> int:
    """An item's place in LONG_FILES (after them all for any other file)."""
    name = item.path.name
    return LONG_FILES.index(name) if name in LONG_FILES else len(LONG_FILES)


def pytest_collection_modifyitems(session, config, items):
    # sorted() is stable: each file's own tests keep their order, and so do the short files.
    items[:] = sorted(items, key=file_rank)
