"""The suite's own order (tests/conftest.py): the long files are handed to the workers first."""

from pathlib import Path
from types import SimpleNamespace

from tests.conftest import LONG_FILES, file_rank, pytest_collection_modifyitems

TESTS = Path(__file__).parent


def test_every_long_file_exists():
    """A renamed file would silently fall back to the alphabetical place."""
    missing = [f for f in LONG_FILES if not (TESTS / f).is_file()]
    assert missing == []


def test_long_files_come_first_in_their_order_and_the_rest_keep_theirs():
    def item(name, test):
        return SimpleNamespace(path=TESTS / name, name=test)

    items = [item("test_a.py", "1"), item(LONG_FILES[1], "x"), item("test_b.py", "2"),
             item(LONG_FILES[0], "y"), item(LONG_FILES[1], "z")]
    assert [file_rank(i) for i in items] == [len(LONG_FILES), 1, len(LONG_FILES), 0, 1]
    pytest_collection_modifyitems(None, None, items)
    assert [i.name for i in items] == ["y", "x", "z", "1", "2"]
