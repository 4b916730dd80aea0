"""Every test that starts the daemon is marked `slow`, so `pytest -m "not slow"` stays a fast
loop as tests are added. Read from the test sources: a test (or a fixture it takes) that calls
one of the daemon starters must carry the mark, or its module must."""

from __future__ import annotations

import ast
from pathlib import Path

TESTS = Path(__file__).resolve().parent
STARTERS = {"tests.daemon_helpers": {"Daemon", "running"}, "labd.daemon": {"run_daemon"}}
"""What starts a daemon: the helpers' process and context manager, and the in-process daemon.
A module's own class that runs `labd run` (test_systemd's Service) counts too."""


def _starters(tree: ast.Module) -> set[str]:
    names = {alias.asname or alias.name for node in ast.walk(tree)  # local imports too
             if isinstance(node, ast.ImportFrom) and node.module in STARTERS
             for alias in node.names if alias.name in STARTERS[node.module]}
    return names | {node.name for node in tree.body if isinstance(node, ast.ClassDef)
                    and '"labd", "run"' in ast.unparse(node)}


def _is_slow_mark(node: ast.expr) -> bool:
    target = node.func if isinstance(node, ast.Call) else node
    return isinstance(target, ast.Attribute) and target.attr == "slow"


def _calls_one_of(starters: set[str], function: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    return any(isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
               and node.func.id in starters for node in ast.walk(function))


def _is_fixture(function: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    return any("fixture" in ast.unparse(d) for d in function.decorator_list)


def unmarked_daemon_tests(source: str) -> list[str]:
    tree = ast.parse(source)
    starters = _starters(tree)
    module_slow = any(
        isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "pytestmark"
                                             for t in node.targets)
        and any(_is_slow_mark(n) for n in ast.walk(node.value) if isinstance(n, ast.expr))
        for node in tree.body)
    functions = [n for n in tree.body if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)]
    fixtures = {f.name: f for f in functions if _is_fixture(f)}
    daemon_fixtures = {name for name, f in fixtures.items() if _calls_one_of(starters, f)}
    changed = True
    while changed:  # fixtures built on daemon fixtures start it too
        grown = {name for name, f in fixtures.items()
                 if {a.arg for a in f.args.args} & daemon_fixtures} | daemon_fixtures
        changed, daemon_fixtures = grown != daemon_fixtures, grown
    if module_slow:
        return []
    return [f.name for f in functions
            if f.name.startswith("test_")
            and (_calls_one_of(starters, f) or {a.arg for a in f.args.args} & daemon_fixtures)
            and not any(_is_slow_mark(d) for d in f.decorator_list)]


def test_every_daemon_test_is_marked_slow() -> None:
    unmarked = {path.name: names for path in sorted(TESTS.glob("test_*.py"))
                if (names := unmarked_daemon_tests(path.read_text()))}
    assert not unmarked, f"mark these @pytest.mark.slow (they start the daemon): {unmarked}"


def test_the_check_sees_a_daemon_test() -> None:
    source = ("import pytest\nfrom tests.daemon_helpers import Daemon\n"
              "@pytest.fixture\ndef up(tmp_path):\n    return Daemon(tmp_path)\n"
              "def test_a(up):\n    pass\n@pytest.mark.slow\ndef test_b(up):\n    pass\n"
              "def test_c():\n    pass\n")
    assert unmarked_daemon_tests(source) == ["test_a"]
    assert unmarked_daemon_tests("import pytest\nfrom tests.daemon_helpers import Daemon\n"
                                 "pytestmark = pytest.mark.slow\n"
                                 "def test_a(tmp_path):\n    Daemon(tmp_path)\n") == []
    # A `running` of another module's is not the daemon's.
    assert unmarked_daemon_tests("def test_a():\n    running()\n") == []
