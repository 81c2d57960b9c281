"""Services load the compiled routines their first sample needs before they announce
themselves (``Classifier.warm_up``, ``services.scipy_parts.warm_up``): until then sample 0 or 1
of every run paid for loading scipy's ``_ckdtree`` (CBA) or ``_lsap`` (MBA, kf, fusion).

Checked on real node processes: once a service's token is up, its process has the routine's
shared object mapped (``/proc/PID/maps``), before it was given any sample. Ports 29050-29052
are this file's.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from services.classifiers import registry
from services.scipy_parts import ROUTINES
from tests.transport.helpers import endpoint, process, router, wait_until
from transport.session import alive_services

pytestmark = pytest.mark.timeout(120)

PORT = 29050
NEEDS = {"cba1": "kd_tree", "cba2": "kd_tree", "mba": "linear_sum_assignment",
         "kf": "linear_sum_assignment"}
"""What each method's first sample needs; sta needs neither."""


def _mapped(pid: int, routine: str) -> bool:
    leaf = ROUTINES[routine].rsplit(".", 1)[1]  # _ckdtree, _lsap
    maps = Path(f"/proc/{pid}/maps").read_text()
    return any(Path(line.split()[-1]).name.startswith(leaf + ".")
               for line in maps.splitlines() if line.endswith(".so"))


def test_warm_up_loads_exactly_what_each_method_needs() -> None:
    code = (
        "import sys\n"
        "from services.classifiers import registry\n"
        "from services.scipy_parts import ROUTINES\n"
        "c = registry.create(sys.argv[1])\n"
        "before = {r for r, mod in ROUTINES.items() if mod in sys.modules}\n"
        "c.warm_up()\n"
        "after = {r for r, mod in ROUTINES.items() if mod in sys.modules}\n"
        "print(sorted(before), sorted(after))\n"
    )
    for method in registry.available():
        out = subprocess.run([sys.executable, "-c", code, method], check=True,
                             capture_output=True, text=True).stdout.split("\n")[0]
        expected = [NEEDS[method]] if method in NEEDS else []
        assert out == f"[] {expected}", (method, out)


@pytest.mark.parametrize(("service", "module", "routine"), [
    ("cba1", ["services.classifiers.node", "--method", "cba1"], "kd_tree"),
    ("mba", ["services.classifiers.node", "--method", "mba"], "linear_sum_assignment"),
    ("fusion", ["services.fusion.node"], "linear_sum_assignment"),
])
def test_a_node_has_its_routine_loaded_when_it_announces(
    service: str, module: list[str], routine: str
) -> None:
    port = PORT + ["cba1", "mba", "fusion"].index(service)
    with router(port) as session, process(
            ["-m", *module, "--connect", endpoint(port), "--log-level", "WARNING"]) as proc:
        assert wait_until(lambda: service in alive_services(session), 30.0), proc.poll()
        assert _mapped(proc.pid, routine), service
