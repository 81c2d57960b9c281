"""The lazy command line: each command imports only its own module, every help still works."""

from __future__ import annotations

import argparse
import contextlib
import io
from collections.abc import Iterator

import pytest

from deploy import cli
from tests.fresh_python import FreshChecks

_CHECKS = FreshChecks()


@pytest.fixture(scope="module", autouse=True)
def _start_every_fresh_check() -> Iterator[None]:
    """Every fresh-interpreter check below started at once (tests/fresh_python.py)."""
    codes = [HELP_CODE, *(_torch_code(c) for c in sorted(set(cli.COMMANDS) - {"train"})),
             *(_numpy_code(c) for c in CONTROL_COMMANDS)]
    with _CHECKS.started(codes):
        yield


_fresh = _CHECKS.result


def _help_of(argv: list[str]) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as info:
        cli.main([*argv, "--help"])
    assert info.value.code == 0
    return out.getvalue()


def test_top_level_help_lists_every_command() -> None:
    text = _help_of([])
    for name, (_module, help_text) in cli.COMMANDS.items():
        assert name in text
        assert help_text.split()[0] in text


@pytest.mark.parametrize("command", sorted(cli.COMMANDS))
def test_every_command_has_its_own_help(command: str) -> None:
    assert f"usage: dynobs {command}" in _help_of([command])


@pytest.mark.parametrize("command", sorted(cli.COMMANDS))
def test_the_listed_help_is_the_commands_own(command: str) -> None:
    parser, problems = cli.build_parser(command)
    assert problems == []
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    listed = {a.dest: a.help for a in sub._choices_actions}
    assert listed[command] == cli.COMMANDS[command][1]


HELP_CODE = (
    "import sys, contextlib, io\n"
    "from deploy import cli\n"
    "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
    "    cli.main(['--help'])\n"
    "heavy = {'numpy', 'zenoh', 'torch', 'msgspec', 'deploy.launcher', 'bench.cli'}\n"
    "assert not heavy & set(sys.modules), heavy & set(sys.modules)\n"
)


def test_help_imports_no_command_module() -> None:
    run = _fresh(HELP_CODE)
    assert run.returncode == 0, run.stderr


def _torch_code(command: str) -> str:
    return (
        "import sys, contextlib, io\n"
        "from deploy import cli\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        f"    cli.main([{command!r}, '--help'])\n"
        "assert 'torch' not in sys.modules\n"
    )


@pytest.mark.parametrize("command", sorted(set(cli.COMMANDS) - {"train"}))
def test_no_command_but_train_imports_torch(command: str) -> None:
    run = _fresh(_torch_code(command))
    assert run.returncode == 0, run.stderr


def test_an_unknown_command_is_a_usage_error() -> None:
    with contextlib.redirect_stderr(io.StringIO()), pytest.raises(SystemExit) as info:
        cli.main(["no-such-command"])
    assert info.value.code == 2


CONTROL_COMMANDS = ["swap", "stop", "status", "echo"]


def _numpy_code(command: str) -> str:
    return (
        "import sys, contextlib, io\n"
        "from deploy import cli\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        f"    cli.main([{command!r}, '--help'])\n"
        "heavy = {'numpy', 'msgspec'} & set(sys.modules)\n"
        "assert not heavy, heavy\n"
    )


@pytest.mark.parametrize("command", CONTROL_COMMANDS)
def test_control_commands_load_no_numpy(command: str) -> None:
    # The commands that only talk to a running pipeline need key names and a session, not
    # the codec: `from protocol import keys` must not pull numpy and msgspec in.
    run = _fresh(_numpy_code(command))
    assert run.returncode == 0, run.stderr
