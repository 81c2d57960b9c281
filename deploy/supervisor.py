"""One supervisor for every process a run or a launch starts (design §11).

``dynobs run`` (:mod:`deploy.launcher`) and each host of ``dynobs launch``
(:mod:`deploy.launch`) hand their services to a :class:`Supervisor`, which

- spawns each one as ``python -m MODULE ...`` in its own process group, its output prefixed
  with its name, and (on Linux) asks it to set ``PR_SET_PDEATHSIG`` at its startup
  (:mod:`services.parent_death`, no ``preexec_fn``) so that it dies with the launcher even
  when the launcher is SIGKILLed; each gets the run id in its environment, so that,
  should it survive anyway, it never joins another run (:mod:`services.run_guard`);
- waits for liveliness tokens (:meth:`Supervisor.wait_alive`);
- polls (:meth:`Supervisor.poll`): a service that died is restarted when its policy says so
  (a classifier, ``restart = "always"`` in ``deploy/graph.toml``), after a backoff that
  doubles from :attr:`RestartPolicy.backoff_s` up to :attr:`RestartPolicy.max_backoff_s`,
  at most :attr:`RestartPolicy.max_restarts` times; otherwise it is failed, and the death of
  an *essential* one (the spine) raises :class:`ServiceFailed`, which ends the run;
- stops everything at the end, the processes marked ``stop_first`` (the recorders, so that
  they finish their files) with their own signal and grace first, then the rest with
  SIGTERM and SIGKILL after a grace period;
- owns the one signal setup: inside ``with Supervisor(...)`` a SIGTERM to the launcher is a
  KeyboardInterrupt, exactly like Ctrl-C, and the previous handler comes back on exit.

A process that exits 0 on its own was stopped on purpose (``dynobs stop``, the end of the
run) and is never restarted.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from types import FrameType, TracebackType
from typing import IO, Any

from services.parent_death import child_env

_print_lock = threading.Lock()


def say(line: str, stream: IO[str] | None = None) -> None:
    """One line to `stream` (stdout), never interleaved with a child's prefixed output."""
    with _print_lock:
        print(line, file=stream or sys.stdout, flush=True)


def warn(line: str) -> None:
    say(line, sys.stderr)


# ---------------------------------------------------------------------------- one process


@dataclass
class Child:
    """One service process and the thread that prefixes its output."""

    name: str
    proc: subprocess.Popen[str]
    reader: threading.Thread
    stopped_by_us: bool = False
    killed: bool = False

    @property
    def returncode(self) -> int | None:
        return self.proc.poll()


def _pump(name: str, stream: IO[str], width: int) -> None:
    for line in stream:
        say(f"{name:>{width}} | {line.rstrip()}")
    stream.close()


def spawn(name: str, argv: Sequence[str], width: int,
          env: Mapping[str, str] | None = None) -> Child:
    """Start `argv` with its output prefixed by `name` (padded to `width`); `env` is added to
    the launcher's environment (the run id, :data:`transport.config.RUN_ID_ENV`)."""
    proc = subprocess.Popen(
        list(argv),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        text=True,
        # The child sets PR_SET_PDEATHSIG itself at startup (services/parent_death.py): no
        # preexec_fn, which is unsafe while this process's Zenoh threads run.
        env=dict(os.environ, PYTHONUNBUFFERED="1", **child_env(), **(env or {})),
        # Own process group: a terminal Ctrl-C reaches only the launcher, which then stops
        # the services in order instead of all of them racing each other.
        start_new_session=True,
    )
    assert proc.stdout is not None
    reader = threading.Thread(target=_pump, args=(name, proc.stdout, width), daemon=True)
    reader.start()
    return Child(name, proc, reader)


def stop_children(children: Sequence[Child], grace_s: float = 5.0,
                  sig: signal.Signals = signal.SIGTERM) -> None:
    """`sig` to each live child, wait up to `grace_s` in all, SIGKILL what is left."""
    for c in children:
        if c.proc.poll() is None:
            c.stopped_by_us = True
            with contextlib.suppress(ProcessLookupError):
                c.proc.send_signal(sig)
    deadline = time.monotonic() + grace_s
    for c in children:
        try:
            c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            c.killed = True
            c.proc.kill()
            c.proc.wait()
    for c in children:
        c.reader.join(timeout=2.0)


# ---------------------------------------------------------------------------- the supervisor


@dataclass(frozen=True)
class RestartPolicy:
    """When a dead service is started again (design §11)."""

    restart: bool = False
    """Restart it when it dies (exit status other than 0, or a signal)."""
    backoff_s: float = 0.25
    """Wait before the first restart; doubled after each one."""
    max_backoff_s: float = 4.0
    """The longest wait between restarts."""
    max_restarts: int = 5
    """Restarts per run; one more death fails the service."""

    def __post_init__(self) -> None:
        if not 0 < self.backoff_s <= self.max_backoff_s:
            raise ValueError(f"backoff_s: must be in (0, max_backoff_s], got {self.backoff_s}")
        if self.max_restarts < 0:
            raise ValueError(f"max_restarts: must be >= 0, got {self.max_restarts}")

    def delay_s(self, restarts_so_far: int) -> float:
        return min(self.max_backoff_s, self.backoff_s * 2.0**restarts_so_far)


NEVER = RestartPolicy()
ALWAYS = RestartPolicy(restart=True)


@dataclass(frozen=True)
class ProcessSpec:
    """One process the supervisor owns."""

    name: str
    argv: tuple[str, ...]
    policy: RestartPolicy = NEVER
    essential: bool = False
    """Its death (beyond its restarts) ends the run: :meth:`Supervisor.poll` raises."""
    stop_first: bool = False
    """Stopped before the others, with `stop_signal` and `stop_grace_s` (recorders, viewers:
    they finish their files while the pipeline still runs)."""
    stop_signal: signal.Signals = signal.SIGTERM
    stop_grace_s: float = 5.0


class ServiceFailed(RuntimeError):
    """An essential service died, or services did not come up in time."""


class Interrupted(Exception):
    """Ctrl-C or SIGTERM while supervising (raised as KeyboardInterrupt's stand-in)."""


def _interrupt(_signum: int, _frame: FrameType | None) -> None:
    raise KeyboardInterrupt


@dataclass
class _Slot:
    spec: ProcessSpec
    child: Child
    restarts: int = 0
    restart_at: float | None = None
    """When a dead child is due to be started again."""
    history: list[Child] = field(default_factory=list)
    """Earlier, dead incarnations."""


class Supervisor:
    """Spawns, watches, restarts and stops the processes of one run; see the module doc.

    `alive` returns the names whose liveliness tokens are present (a Zenoh query of the
    run's router); `width` pads the output prefixes; `env` is added to every child's
    environment (the run id: a service joins only its run's router, services/run_guard.py).
    """

    def __init__(self, alive: Callable[[], set[str]], width: int = 10,
                 env: Mapping[str, str] | None = None) -> None:
        self._alive = alive
        self.width = width
        self.env = dict(env or {})
        self._slots: dict[str, _Slot] = {}
        self.failed: list[str] = []
        self._old_term: Any = None

    # -- signals

    def __enter__(self) -> Supervisor:
        if threading.current_thread() is threading.main_thread():
            # The services live in their own process groups; a SIGTERM to the launcher must
            # still stop them, so it is treated like Ctrl-C.
            self._old_term = signal.signal(signal.SIGTERM, _interrupt)
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop_all()
        if self._old_term is not None:
            signal.signal(signal.SIGTERM, self._old_term)
            self._old_term = None

    # -- processes

    def start(self, spec: ProcessSpec) -> Child:
        if spec.name in self._slots:
            raise ValueError(f"{spec.name}: already supervised")
        child = spawn(spec.name, spec.argv, self.width, self.env)
        self._slots[spec.name] = _Slot(spec, child)
        return child

    def start_all(self, specs: Iterable[ProcessSpec]) -> None:
        for spec in specs:
            self.start(spec)

    @property
    def children(self) -> list[Child]:
        """Every process started, earlier incarnations of restarted ones included."""
        return [c for s in self._slots.values() for c in (*s.history, s.child)]

    def restarts(self) -> dict[str, int]:
        return {name: s.restarts for name, s in self._slots.items() if s.restarts}

    def alive(self) -> set[str]:
        return self._alive()

    def _fail(self, name: str, message: str) -> None:
        if name not in self.failed:
            self.failed.append(name)
            warn(f"error: {name} {message}")

    def poll(self) -> None:
        """Restart or fail what died; :class:`ServiceFailed` if an essential one is failed."""
        now = time.monotonic()
        for name, slot in self._slots.items():
            if name in self.failed:
                continue
            if slot.restart_at is not None:
                if now >= slot.restart_at:
                    slot.history.append(slot.child)
                    slot.child = spawn(name, slot.spec.argv, self.width, self.env)
                    slot.restart_at = None
                    slot.restarts += 1
                    warn(f"restarted {name} (pid {slot.child.proc.pid}, restart "
                         f"{slot.restarts} of at most {slot.spec.policy.max_restarts})")
                continue
            rc = slot.child.proc.poll()
            if rc is None or slot.child.stopped_by_us:
                continue
            policy = slot.spec.policy
            if rc != 0 and policy.restart and slot.restarts < policy.max_restarts:
                delay = policy.delay_s(slot.restarts)
                slot.restart_at = now + delay
                warn(f"warning: {name} exited with status {rc}; restarting in {delay:g} s")
            elif rc != 0 or slot.spec.essential:
                gave_up = " (no restarts left)" if policy.restart and rc != 0 else ""
                self._fail(name, f"exited with status {rc}{gave_up}")
        essential = [n for n in self.failed if n in self._slots and self._slots[n].spec.essential]
        if essential:
            raise ServiceFailed(f"{', '.join(essential)} failed")

    def wait_alive(self, want: set[str], timeout_s: float, what: str = "services",
                   check: Callable[[set[str]], None] | None = None,
                   where: Callable[[set[str]], str] | None = None) -> None:
        """Until every name in `want` has a liveliness token; :class:`ServiceFailed` when one
        of ours fails first or `timeout_s` passes. `check(names)` may raise to give up early
        (another host went away); `where` names the missing ones for the messages."""
        describe = where or (lambda names: ", ".join(sorted(names)))
        deadline = time.monotonic() + timeout_s
        next_note = time.monotonic() + 5.0
        while missing := want - (names := self.alive()):
            self.poll()
            if any(n in want for n in self.failed):
                raise ServiceFailed(f"{', '.join(n for n in self.failed if n in want)} "
                                    "failed to start")
            if check is not None:
                check(names)
            now = time.monotonic()
            if now > deadline:
                raise ServiceFailed(f"{what} not up after {timeout_s:g} s: {describe(missing)}")
            if now >= next_note:
                say(f"waiting for {describe(missing)}")
                next_note = now + 5.0
            time.sleep(0.1)

    def stop_all(self) -> None:
        """The ``stop_first`` processes with their own signals, then the rest (idempotent)."""
        for slot in self._slots.values():
            slot.restart_at = None
        first = [s for s in self._slots.values() if s.spec.stop_first]
        for slot in first:
            stop_children([slot.child], slot.spec.stop_grace_s, slot.spec.stop_signal)
        rest = [s.child for s in self._slots.values() if not s.spec.stop_first]
        stop_children(rest, max((s.spec.stop_grace_s for s in self._slots.values()),
                                default=5.0))

    def report_exits(self) -> None:
        """Add every child that exited badly (or needed SIGKILL) to :attr:`failed`."""
        for name, slot in self._slots.items():
            c = slot.child
            if name not in self.failed and (c.killed or c.proc.returncode not in (0, None)):
                self._fail(name, f"exited with status {c.proc.returncode}"
                           + (" after SIGKILL" if c.killed else ""))
