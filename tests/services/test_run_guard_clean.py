"""The run guard leaves another run's router cleanly (review of issue #16 item 5).

In-process: a guarded Node (run id in the environment) whose router is replaced by another
run's must stop its loop, undeclare and close, and only then end with EXIT_OTHER_RUN (a
``SystemExit`` out of its close) — never ``os._exit`` from the Zenoh callback, which would
end this very test process and lose a recorder's file. The guard's transport-events
listener is undeclared when the node closes. Ports 29001-29002 are this file's.
"""

from __future__ import annotations

import pytest
import zenoh

from services.run_guard import EXIT_OTHER_RUN
from services.runtime import Node, NodeConfig
from tests.transport.helpers import endpoint, wait_until
from transport.config import RUN_ID_ENV, new_run_id, profile, to_zenoh

pytestmark = pytest.mark.timeout(120)

PORT = 29001


def test_a_node_linked_to_another_runs_router_stops_cleanly_then_exits(
        monkeypatch: pytest.MonkeyPatch) -> None:
    run_id, other = new_run_id(), new_run_id()
    monkeypatch.setenv(RUN_ID_ENV, run_id)
    router = zenoh.open(to_zenoh({**profile("router", listen=[endpoint(PORT)]), "id": run_id}))
    node = Node("guarded", NodeConfig(connect=(endpoint(PORT),)), handle_signals=False)
    assert node._run_guard is None  # set in __init__, not only in __enter__
    finished = False
    try:
        with pytest.raises(SystemExit) as exit_info, node:
            guard = node._run_guard
            assert guard is not None and guard.listener is not None
            router.close()
            router = zenoh.open(to_zenoh({**profile("router", listen=[endpoint(PORT)]),
                                                  "id": other}))
            assert wait_until(lambda: not node.running, 30.0)
            assert node.session is not None  # stopped, not yet closed: the loop closes
            finished = True  # e.g. a recorder writing its file's end here
        assert exit_info.value.code == EXIT_OTHER_RUN
        assert finished
        assert node.session is None and guard.listener is None
    finally:
        router.close()


def test_an_unguarded_node_closes_normally(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(RUN_ID_ENV, raising=False)
    router = zenoh.open(to_zenoh(profile("router", listen=[endpoint(PORT + 1)])))
    try:
        with Node("plain", NodeConfig(connect=(endpoint(PORT + 1),)),
                  handle_signals=False) as node:
            assert node._run_guard is None
        assert node.session is None
    finally:
        router.close()
