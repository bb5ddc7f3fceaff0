"""One grammar across the ``blimp`` subcommands: grouped help, --version, one --duration, link-check,
and a failed zenoh connection that says which router it tried and how to start one."""

from __future__ import annotations

import argparse
import socket
from importlib.metadata import version
from pathlib import Path

import pytest

import commands
from blimp.cli_grammar import DURATION_HELP
from blimp.zenoh_session import ZenohConnectError, open_session


def _closed_tcp_port() -> int:
    """A loopback TCP port nobody listens on (bound, then closed)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _subparser(name: str, *more: str) -> argparse.ArgumentParser:
    action = next(a for a in commands.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    parser: argparse.ArgumentParser = action.choices[name]
    for sub in more:
        inner = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = inner.choices[sub]
    return parser


def test_help_groups_the_subcommands_and_starts_from_demo(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        commands.main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "Start here: 'blimp demo'" in text
    titles = [f"  {t}:" for t, _ in commands.GROUPS]
    assert [text.index(t) for t in titles] == sorted(text.index(t) for t in titles)
    listed = {n for _, names in commands.GROUPS for n in names}
    assert listed == set(commands.SUBCOMMANDS) - {"hover"}  # every subcommand in a group, the old name hidden
    assert "    link-check" in text and "hover" not in text.split("subcommands:")[1]


def test_version_comes_from_the_package_metadata(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        commands.main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"blimp {version('blimp-gcs')}"


@pytest.mark.parametrize("path", [("emulator",), ("gcs",), ("web",), ("demo",), ("link-check",), ("log", "record")])
def test_duration_means_one_thing_everywhere(path: tuple[str, ...]) -> None:
    action = next(a for a in _subparser(*path)._actions if "--duration" in a.option_strings)
    assert action.help is not None and action.help.startswith(DURATION_HELP)


def test_link_check_is_the_old_hover_and_needs_no_vehicle_to_finish(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    p = commands.build_parser()
    new = p.parse_args(["link-check", "--mavlink", "udpin:127.0.0.1:0", "--duration", "0.2"])
    old = p.parse_args(["hover", "--link", "udpin:127.0.0.1:0", "--duration", "0.2"])
    assert (new.mavlink, new.duration, new.altitude) == (old.mavlink, old.duration, old.altitude)
    assert commands.main(["hover", "--link", "udpin:127.0.0.1:0", "--duration", "0.2"]) == 0
    captured = capsys.readouterr()
    assert "link check finished: 0 messages received" in captured.out
    assert "deprecated: use 'blimp link-check'" in captured.err


def test_a_client_without_its_router_names_the_endpoint_and_how_to_start_one() -> None:
    endpoint = f"tcp/127.0.0.1:{_closed_tcp_port()}"
    with pytest.raises(ZenohConnectError) as exc:
        open_session("client", connect=[endpoint])
    message = str(exc.value)
    assert endpoint in message and "blimp router" in message and "blimp demo" in message


def test_a_process_whose_router_is_down_exits_1_with_that_message(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    endpoint = f"tcp/127.0.0.1:{_closed_tcp_port()}"
    code = commands.main(["log", "record", "--out", str(tmp_path / "x.mcap"), "--connect", endpoint, "--mode",
                          "client", "--duration", "1"])
    err = capsys.readouterr().err
    assert code == 1
    assert f"blimp log: cannot open a zenoh session in client mode: no zenoh router answered at {endpoint}" in err
    assert "'blimp router'" in err


def test_gcs_sim_clock_duration_counts_station_seconds_from_the_first_sample() -> None:
    from controllers.registry import build_controller
    from gcs.process import GcsProcess, ProcessOptions
    from gcs.station import GcsConfig, make_station

    cfg = GcsConfig(controllers=("pid",), clock="sim")
    station = make_station(cfg, controllers={"pid": build_controller("pid")})
    proc = GcsProcess(cfg, ProcessOptions(duration_s=2.0), station)
    assert proc._elapsed_s(100.0) == 0.0  # no sensor yet: the sim clock has not started
    proc._advance_clock(5_000_000_000)
    proc._advance_clock(6_500_000_000)
    assert proc._elapsed_s(100.0) == pytest.approx(1.5)
    real = GcsConfig(controllers=("pid",))
    rt = GcsProcess(real, ProcessOptions(), make_station(real, controllers={"pid": build_controller("pid")}))
    assert rt._elapsed_s(3.25) == 3.25


def test_a_first_run_says_it_compiles_the_kernels(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import commands

    assert commands.compiled_kernels_cached()  # this checkout: the session's warm-up compiled them
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))  # an empty cache: a fresh machine's first run
    assert not commands.compiled_kernels_cached()
    assert {"demo", "emulator", "gcs", "campaign"} <= commands.KERNEL_COMMANDS
    assert "router" not in commands.KERNEL_COMMANDS  # the router runs none (and must not import numba)
