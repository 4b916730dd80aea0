"""Every Python example in the README runs as written, so the README cannot drift from the code.

Each ```python block is run on its own, from the repository root (its paths are relative to
it), with the API examples pointed at a real API server on loopback through the config's
environment variables.
"""

from __future__ import annotations

import contextlib
import io
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.test_api import ServerThread

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
BLOCK = re.compile(r"^```python\n(.*?)^```$", re.MULTILINE | re.DOTALL)


def python_blocks() -> list[tuple[int, str]]:
    """(line number, code) of each ```python block."""
    text = README.read_text()
    return [(text.count("\n", 0, match.start()) + 1, match.group(1))
            for match in BLOCK.finditer(text)]


def test_the_readme_has_python_examples() -> None:
    assert len(python_blocks()) >= 3


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerThread]:
    running = ServerThread(tmp_path_factory.mktemp("state"))
    yield running
    running.stop()


@pytest.mark.parametrize(("line", "code"), python_blocks(),
                         ids=[f"README.md:{line}" for line, _ in python_blocks()])
def test_the_example_runs(line: int, code: str, server: ServerThread,
                          monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)
    monkeypatch.setenv("LABD_API__ENDPOINT", server.endpoint)
    monkeypatch.setenv("LABD_API__EVENTS_ENDPOINT", server.events_endpoint)
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(code, f"README.md:{line}", "exec"), {"__name__": "__readme__"})
    assert printed.getvalue(), "the example prints what it shows"
    # What an example says it prints, it prints: `print(...)  # <output>: why`.
    for expected in re.findall(r"print\(.*\)\s+# (-?[\d.]+ \w+):", code):
        assert expected in printed.getvalue()
