"""The suite's pytest fixtures: child processes that always get stopped (`spawn`), and the
session's summary of what the harness had to resend. Everything else the tests share is the
package's (kestrel_tools.harness), imported as any user imports it."""

import pytest

from kestrel_tools.harness import Process
from kestrel_tools.harness import mavclient as harness_client


@pytest.fixture
def spawn(tmp_path):
    """spawn(args, name, cwd=..., stdin=..., env=...) starts a process logging to
    tmp_path/name.log; all are stopped at teardown, after the callables added with
    spawn.on_teardown."""
    started = []
    finalizers = []

    def _spawn(args, name="proc", **kwargs):
        p = Process(args, tmp_path / f"{name}.log", **kwargs)
        started.append(p)
        return p

    _spawn.on_teardown = finalizers.append
    yield _spawn
    for f in reversed(finalizers):
        f()
    for p in started:
        p.stop()


def pytest_terminal_summary(terminalreporter):
    """How often the harness had to resend a command or a parameter (answers lost or late), and
    what the clients' sockets dropped."""
    if harness_client.RESENDS:
        terminalreporter.write_line("harness resends: " + ", ".join(
            f"{k} x{v}" for k, v in sorted(harness_client.RESENDS.items())))
    if harness_client.CLIENT_DROPS:
        terminalreporter.write_line(f"datagrams dropped by full client sockets: {harness_client.CLIENT_DROPS}")
