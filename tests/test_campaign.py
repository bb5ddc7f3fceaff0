"""Flight campaigns (studies.campaign): spec validation, determinism across engines, crash retry, resume, logs.

Tiny campaigns of short flights (one target 1-2 m away, 15 s deadline, 3 s hold; PID and SMC, cheap)
on the local pool with 1 and 2 workers and on a local Ray must give identical per-flight records.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from blimp.flightlog import load_log, read_info
from commands import main
from studies.campaign.engine import JSONL, comparable, read_jsonl, run_campaign
from studies.campaign.flight import CRASH_ENV
from studies.campaign.missions import FlightPlan, all_plans, sample_plan
from studies.campaign.report import summarize, wilson
from studies.campaign.spec import CampaignSpec, SpecError, load_spec, spec_from_mapping

REPO = Path(__file__).resolve().parents[1]
TINY: dict[str, Any] = {"campaign": {
    "name": "tiny", "controllers": ["pid", "smc"], "flights_per_controller": 2, "seed": 7,
    "mission": {"targets": 1, "north_m": [-2.0, 2.0], "east_m": [-2.0, 2.0], "altitude_m": [1.0, 1.5],
                "leg_max_m": 2.0, "deadline_s": 15.0, "hold_s": 3.0, "radius_m": 0.5},
    "wind": {"speed_m_s": [0.0, 0.8], "turbulence_fraction": 0.15},
    "mismatch": {"drag": [0.8, 1.2], "added_mass": [0.8, 1.2]}}}


def tiny(**campaign: Any) -> CampaignSpec:
    return spec_from_mapping({"campaign": {**TINY["campaign"], **campaign}})


def _same(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> None:
    assert [r["key"] for r in a] == [r["key"] for r in b]
    for x, y in zip(a, b, strict=True):
        assert comparable(x) == comparable(y), x["key"]


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, Any]]]:
    out = tmp_path_factory.mktemp("w1")
    res = run_campaign(tiny(), out, workers=1)
    assert res.complete and res.flown == 4
    return out, res.records


# ----------------------------------------------------------------------------------------------
# the spec


@pytest.mark.parametrize(("patch", "match"), [
    ({"bogus": 1}, r"campaign\.bogus: unknown key"),
    ({"mission": {"radius": 0.5}}, r"campaign\.mission\.radius: unknown key"),
    ({"wind": {"speed_m_s": [2.0, 1.0]}}, r"campaign\.wind\.speed_m_s: range reversed \(2 > 1\)"),
    ({"flights_per_controller": 0}, r"campaign\.flights_per_controller: must be in \[1, "),
    ({"controllers": ["pid", "nope"]}, r"campaign\.controllers: unknown controller 'nope'"),
    ({"estimator": "sonar"}, r"campaign\.estimator: expected one of vicon, gps, truth, got 'sonar'"),
    ({"start": {"mode": "sky"}}, r"campaign\.start\.mode: expected one of air, ground"),
    ({"mission": {"targets": [3, 1]}}, r"campaign\.mission\.targets: range reversed"),
    ({"airframe": "no_such_vehicle.toml"}, r"airframe: .*no_such_vehicle"),
])
def test_a_bad_spec_is_refused_in_one_line_naming_the_field(patch: dict[str, Any], match: str) -> None:
    data = {"campaign": {**TINY["campaign"], **patch}}
    with pytest.raises(SpecError, match=match) as exc:
        spec_from_mapping(data)
    assert "\n" not in str(exc.value)


def test_a_spec_file_error_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[campaign]\nflights_per_controller = 0\n")
    with pytest.raises(SpecError, match=r"campaign spec .*bad\.toml: campaign\.flights_per_controller"):
        load_spec(path)


def test_the_shipped_specs_load() -> None:
    specs = {p.stem: load_spec(p) for p in sorted((REPO / "config" / "campaigns").glob("*.toml"))}
    assert set(specs) >= {"indoor", "outdoor", "thesis_points", "wind_sweep"}
    indoor = specs["indoor"]
    assert indoor.mission.radius_m == 0.5 and indoor.mission.deadline_s == 40.0 and indoor.mission.hold_s == 10.0
    assert indoor.mission.targets == (1, 5) and indoor.mission.leg_max_m == 6.0
    assert indoor.wind.speed_m_s == (0.0, 1.5) and indoor.wind.turbulence_fraction == 0.15
    assert specs["outdoor"].vehicle().airframe == "finned" and specs["outdoor"].mission.radius_m == 2.0
    assert len(sample_plan(specs["thesis_points"], "pid", 0).targets_ned_m) == 4
    for band, speeds in (("0-4", (0.0, 4.0)), ("4-6", (4.0, 6.0))):  # the flight-in-wind issue's finned bands
        finned = specs[f"indoor_finned_{band}"]
        assert finned.vehicle().airframe == "finned" and finned.wind.speed_m_s == speeds
        assert finned.mission == indoor.mission


def test_a_flight_is_drawn_from_the_master_seed_and_its_index_only() -> None:
    spec = load_spec(REPO / "config" / "campaigns" / "indoor.toml")
    a, b = sample_plan(spec, "pid", 3), sample_plan(spec, "mpc", 3)
    assert a.targets_ned_m == b.targets_ned_m and a.wind_from_deg == b.wind_from_deg  # paired across controllers
    assert a.sensor_seed == b.sensor_seed and a.mismatch == b.mismatch
    assert sample_plan(spec, "pid", 4).targets_ned_m != a.targets_ned_m
    assert sample_plan(replace(spec, seed=2), "pid", 3).targets_ned_m != a.targets_ned_m
    assert FlightPlan.from_dict(json.loads(json.dumps(a.to_dict()))) == a
    for p in all_plans(replace(spec, flights_per_controller=30)):
        assert 1 <= len(p.targets_ned_m) <= 5 and 0.0 <= p.wind_speed_m_s <= 1.5
        assert p.turbulence_sigma_m_s == pytest.approx(0.15 * p.wind_speed_m_s)
        prev = p.start_ned_m
        for t in p.targets_ned_m:
            assert -4.0 <= t[0] <= 4.0 and -4.0 <= t[1] <= 4.0 and -2.0 <= t[2] <= -1.0
            assert sum((x - y) ** 2 for x, y in zip(t, prev, strict=True)) ** 0.5 <= 6.0 + 1e-9
            prev = t


def test_wilson_interval_matches_the_known_values() -> None:
    lo, hi = wilson(8, 10)
    assert (round(lo, 3), round(hi, 3)) == (0.490, 0.943)
    assert wilson(0, 0) == (0.0, 1.0)
    lo, hi = wilson(10, 10)
    assert hi == pytest.approx(1.0) and lo == pytest.approx(0.7225, abs=1e-4)


# ----------------------------------------------------------------------------------------------
# the engines


def test_two_workers_fly_the_same_flights_as_one(one_worker: tuple[Path, list[dict[str, Any]]],
                                                 tmp_path: Path) -> None:
    _, records = one_worker
    res = run_campaign(tiny(), tmp_path, workers=2)
    _same(records, res.records)
    figs = [r["figures"] for r in records]
    assert all(r["status"] == "ok" and r["attempts"] == 1 for r in records)
    assert all(f["targets"] == 1 and f["energy_n_s"] > 10.0 and f["flight_s"] < 25.0 for f in figs)
    assert all(f["max_excursion_m"] > 0.0 and f["wind_estimate_rms_m_s"] is not None for f in figs)
    # the VICON estimate against the truth: millimetres to centimetres, not zero (it is measured, not copied)
    assert all(0.0 < f["estimate_error"]["position_rms_m"] < 0.1 for f in figs), [f["estimate_error"] for f in figs]
    reached = [f for f in figs if f["success"]]
    assert reached, "no tiny flight reached its target"
    assert all(0.0 < f["time_to_reach_s"][0] <= 15.0 and f["hold_rms_m"][0] < 0.5 for f in reached)
    s = summarize(tiny(), records)
    assert set(s) == {"pid", "smc"} and s["pid"]["n"] == 2


def test_a_killed_worker_has_its_flight_retried_once(one_worker: tuple[Path, list[dict[str, Any]]],
                                                     tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _, records = one_worker
    monkeypatch.setenv(CRASH_ENV, f"pid-0001:{tmp_path / 'crashed-once'}")
    res = run_campaign(tiny(), tmp_path / "out", workers=2)
    assert (tmp_path / "crashed-once").exists()  # the worker did die
    assert res.complete
    by_key = {r["key"]: r for r in res.records}
    assert by_key["pid-0001"]["attempts"] == 2 and by_key["pid-0001"]["status"] == "ok"
    _same(records, res.records)


def test_a_flight_that_kills_its_worker_twice_becomes_an_error_record(tmp_path: Path,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(CRASH_ENV, "smc-0000:")
    spec = tiny(controllers=["smc"], flights_per_controller=1)
    res = run_campaign(spec, tmp_path, workers=1)
    assert res.complete and len(res.records) == 1
    rec = res.records[0]
    assert rec["status"] == "error" and rec["attempts"] == 2 and not rec["success"]
    assert "died" in rec["error"] and rec["plan"]["index"] == 0
    assert summarize(spec, res.records)["smc"]["errors"] == ["smc-0000"]


def test_an_interrupted_campaign_resumes_without_reflying(one_worker: tuple[Path, list[dict[str, Any]]],
                                                          tmp_path: Path) -> None:
    _, records = one_worker
    first = run_campaign(tiny(), tmp_path, workers=2, max_flights=2)
    assert not first.complete and first.flown == 2
    before = read_jsonl(tmp_path / JSONL)
    assert set(before) == {"pid-0000", "pid-0001"}
    second = run_campaign(tiny(), tmp_path, workers=2)
    assert second.complete and second.flown == 2
    lines = (tmp_path / JSONL).read_text().splitlines()
    assert sorted(json.loads(x)["key"] for x in lines) == ["pid-0000", "pid-0001", "smc-0000", "smc-0001"]
    assert read_jsonl(tmp_path / JSONL)["pid-0000"] == before["pid-0000"]  # kept, not re-flown
    _same(records, second.records)
    with pytest.raises(ValueError, match="recorded from another spec"):
        run_campaign(tiny(seed=8), tmp_path, workers=1)


def test_a_failed_flight_leaves_an_mcap_with_the_live_schemas(tmp_path: Path) -> None:
    # 3 m away with a 2 s deadline: no vehicle gets there in time
    spec = tiny(controllers=["pid"], flights_per_controller=1,
                mission={"points": [[3.0, 0.0, 1.0]], "deadline_s": 2.0, "hold_s": 1.0, "radius_m": 0.5})
    res = run_campaign(spec, tmp_path, workers=1)
    rec = res.records[0]
    assert rec["status"] == "ok" and not rec["success"] and rec["figures"]["targets_reached"] == 0
    assert rec["figures"]["per_target"][0]["given_up"]
    path = tmp_path / rec["log"]
    info = read_info(path)
    assert info.complete and info.messages > 100
    topics = {c.topic.removeprefix("blimp/harness/"): c for c in info.channels}
    assert {"sensor/vicon", "vehicle/status", "operator/command", "operator/targets", "gcs/estimate",
            "gcs/reference", "gcs/force_cmd", "gcs/status", "gcs/vehicle_cmd"} <= set(topics)
    assert all(c.schema_name and c.schema_encoding == "jsonschema" and c.messages > 0 for c in info.channels)
    log = load_log(path)
    assert len(log) == info.messages
    assert log.log_times_ns == sorted(log.log_times_ns)
    # Foxglove's own schemas added afterwards, as docs/campaigns.md says: blimp log foxglove IN OUT
    from commands import main as blimp_main

    viewed = tmp_path / "viewed.mcap"
    assert blimp_main(["log", "foxglove", str(path), str(viewed)]) == 0
    vtopics = {c.topic: c for c in read_info(viewed).channels}
    assert vtopics["/harness/pose"].schema_name == "foxglove.PoseInFrame"
    assert vtopics["/harness/pose"].schema_encoding == "protobuf" and vtopics["/harness/pose"].messages > 10
    assert len(load_log(viewed)) == info.messages  # the wire channels as they were


def test_the_figures_of_a_campaign_that_reached_no_target(one_worker: tuple[Path, list[dict[str, Any]]],
                                                         tmp_path: Path) -> None:
    """Found on the finned airframe at 4-6 m/s: no flight reached a target, and the time-to-reach histogram of
    NaNs raised ("autodetected range of [nan, nan]") before results.json was written."""
    import copy

    from studies.campaign.report import plot_all

    _, records = one_worker
    nothing = copy.deepcopy(records)
    for r in nothing:
        r["figures"]["time_to_reach_s"] = []
    names = plot_all(tmp_path, tiny(), summarize(tiny(), nothing), nothing)
    assert "time_to_reach.png" in [Path(n).name for n in names]
    assert (tmp_path / "time_to_reach.png").stat().st_size > 500


def test_the_cli_reports_and_reflies_one_flight_exactly(one_worker: tuple[Path, list[dict[str, Any]]],
                                                        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out, _ = one_worker
    spec = tmp_path / "tiny.toml"
    spec.write_text(_toml(TINY))
    assert main(["campaign", str(spec), "--out", str(out), "--workers", "1"]) == 0  # all resumed: report only
    doc = json.loads((out / "results.json").read_text())
    assert len(doc["flights"]) == 4 and doc["run"]["flown"] == 0
    assert {"pid", "smc"} == set(doc["summary"])
    for name in ("report.md", "success_vs_wind_speed.png", "success_vs_relative_wind.png", "time_to_reach.png",
                 "worst_tracks.png"):
        assert (out / name).stat().st_size > 500, name
    assert "95 % CI" in (out / "report.md").read_text()
    capsys.readouterr()
    assert main(["campaign", str(spec), "--out", str(out), "--flight", "smc-0001"]) == 0
    assert "identical to the recorded flight" in capsys.readouterr().out
    assert main(["campaign", str(tmp_path / "missing.toml"), "--out", str(out)]) == 2


def _toml(data: dict[str, Any]) -> str:
    """The tiny spec as TOML (numbers, strings and lists; tables one level down)."""
    def val(v: Any) -> str:
        return json.dumps(v)

    c = data["campaign"]
    lines = ["[campaign]"] + [f"{k} = {val(v)}" for k, v in c.items() if not isinstance(v, dict)]
    for k, v in c.items():
        if isinstance(v, dict):
            lines += [f"[campaign.{k}]"] + [f"{kk} = {val(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


@pytest.fixture
def local_ray() -> Iterator[Any]:
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": os.environ.get("PYTHONPATH", str(REPO))}})
    try:
        yield ray
    finally:
        ray.shutdown()


def test_ray_flies_the_same_flights_as_the_local_pool(one_worker: tuple[Path, list[dict[str, Any]]],
                                                      tmp_path: Path, local_ray: Any) -> None:
    _, records = one_worker
    res = run_campaign(tiny(), tmp_path, use_ray=True)
    assert res.engine == "ray" and res.complete
    _same(records, res.records)


def test_the_robust_tuning_cost_and_settings() -> None:
    from controllers.pid import PidConfig
    from controllers.registry import build_controller
    from studies.campaign.tune import campaign_cost, gain_value, settings_of

    good = {"success": True, "figures": {"max_excursion_m": 1.0, "energy_n_s": 200.0}}
    bad = {"success": False, "figures": {"max_excursion_m": 50.0, "energy_n_s": 600.0}}
    refused = {"success": False, "figures": None}
    assert campaign_cost([good, good]) == pytest.approx(0.0 + 1.0 / 5.0 + 0.2)
    assert campaign_cost([good, bad]) == pytest.approx(5.0 + (1.0 + 20.0) / 2 / 5.0 + 0.4)
    assert campaign_cost([refused]) == pytest.approx(10.0 + 4.0 + 1.0)
    cfg = PidConfig()
    table = settings_of(cfg)
    assert build_controller("pid", settings=table).config == cfg  # type: ignore[attr-defined]
    assert gain_value(cfg, "lateral.kp") == cfg.lateral.kp


def test_an_outdoor_flight_flies_on_the_gps_imu_estimate(tmp_path: Path) -> None:
    """estimator = "gps": the station estimates from the emulated GNSS, IMU and altimeter; a 2 m radius."""
    spec = tiny(estimator="gps", controllers=["pid"], flights_per_controller=1,
                mission={**TINY["campaign"]["mission"], "radius_m": 2.0, "deadline_s": 30.0})
    res = run_campaign(spec, tmp_path, workers=1)
    assert res.complete and res.flown == 1
    (rec,) = res.records
    assert rec["status"] == "ok", rec
    f = rec["figures"]
    assert f["flight_s"] > 5.0  # flown past the start (9.9 s: the target reached within 2 m and held 3 s)
    assert f["final_state"] == "armed"  # the GPS estimate stayed healthy: no failsafe
    assert f["max_excursion_m"] < 20.0  # measured 11.2 m: the PID on a GNSS-grade estimate (1 m white + 1.5 m
    # wandering per axis, 2 m vertical), not lost; outdoor flight quality is the flight-in-wind issue
    err = f["estimate_error"]  # the EKF against the truth: GPS-grade across, the altimeter's in height
    assert 0.3 < err["horizontal_rms_m"] < 4.0 and err["height_rms_m"] < 0.3 and err["yaw_rms_deg"] < 5.0, err


def test_a_flight_flies_on_one_blas_thread_and_puts_the_count_back(monkeypatch: pytest.MonkeyPatch) -> None:
    """One OpenBLAS thread while a flight flies (the same arithmetic on any core count and engine; no threads
    competing with the pool's other worker), the libraries' own counts afterwards."""
    import numpy  # noqa: F401 - its OpenBLAS and scipy's are the ones counted
    import scipy.linalg  # noqa: F401

    from studies.campaign import flight
    from studies.campaign.blas import blas_threads, one_blas_thread

    before = blas_threads()
    if not before:
        pytest.skip("no OpenBLAS loaded (another BLAS): nothing to set")
    with one_blas_thread():
        assert blas_threads() == [1] * len(before)
    assert blas_threads() == before
    seen: list[list[int]] = []

    def run_one(*_: Any, **__: Any) -> Any:
        seen.append(blas_threads())
        raise RuntimeError("stop here")

    monkeypatch.setattr(flight, "_run_one", run_one)
    with pytest.raises(RuntimeError, match="stop here"):
        flight.fly(sample_plan(tiny(), "pid", 0))
    assert seen == [[1] * len(before)] and blas_threads() == before


def test_two_records_differing_only_in_the_clock_are_the_same_flight() -> None:
    """The solver's own timing (the MPC's p99 solve time and its deadline misses) and the wall time are the
    machine's clock, not the flight: re-flying an MPC flight must still say "identical"."""
    fig: dict[str, Any] = {"success": False, "energy_n_s": 1.5, "wall_s": 2.0, "solve_time_p99_ms": 0.05,
                           "deadline_misses": 0}
    a = {"key": "mpc-0000", "attempts": 1, "figures": fig}
    b = {**a, "attempts": 2, "figures": {**fig, "wall_s": 3.0, "solve_time_p99_ms": 0.09, "deadline_misses": 1}}
    assert comparable(a) == comparable(b)
    c = {**a, "figures": {**fig, "energy_n_s": 1.6}}
    assert comparable(a) != comparable(c)


def test_the_mpc_weights_are_tuned_on_a_campaign_and_validated_on_held_out_flights(tmp_path: Path) -> None:
    """``blimp tune mpc --campaign``: each particle's weights fly as the MPC's settings table (the flown
    controller's config carries them), the swarm's best is written as ``[gcs.mpc]`` that the registry reads
    back, and ``--validate`` flies further flights (not the swarm's) with the initial and the tuned weights."""
    import tomllib

    from blimp.config import ConfigError
    from controllers.registry import controller_config
    from studies.campaign.tune import (
        MPC_WEIGHTS,
        _mpc_initial,
        mpc_settings,
        mpc_weight_values,
        tune_mpc_on_campaign,
        validate_settings,
    )
    from studies.pso import PsoConfig

    spec = tiny(controllers=["mpc"])
    initial = _mpc_initial(spec)
    names = tuple(b.name for b in MPC_WEIGHTS)
    x0 = mpc_weight_values(initial, names)
    assert mpc_settings(initial, names, x0) == {"position_output_weights": list(initial.position_output_weights),
                                                "move_weights": list(initial.move_weights),
                                                "state_weights": list(initial.state_weights)}
    table = mpc_settings(initial, names, x0 * 2.0)
    cfg = controller_config("mpc", settings=table)
    assert cfg.position_output_weights[0] == 2.0 * initial.position_output_weights[0]
    assert cfg.state_weights[3] == 2.0 * initial.state_weights[3] and cfg.move_weights == tuple([2 * x0[3]] * 3)
    with pytest.raises(ConfigError, match="move_weights"):
        controller_config("mpc", settings={"move_weights": [1.0, 1.0]})
    pso = PsoConfig(particles=2, iterations=1, seed=1, bounds=MPC_WEIGHTS[:2])
    result, flown, _ = tune_mpc_on_campaign(spec, pso, 1, tmp_path / "swarm", workers=1)
    assert flown == 4 and math.isfinite(result.best_cost) and result.best_cost <= result.initial_cost
    assert set(result.best_gains) == {"position_horizontal", "position_vertical"}
    written = tomllib.loads("[gcs.mpc]\n" + "\n".join(f"{k} = {v}" for k, v in result.config.items()))
    assert controller_config("mpc", settings=written["gcs"]["mpc"]).position_output_weights[2] == pytest.approx(
        result.best_gains["position_vertical"])
    val = validate_settings(spec, "mpc", {"initial": None, "tuned": result.config}, 1, 2, tmp_path / "val", workers=1)
    assert set(val) == {"initial", "tuned"} and all(v["flights"] == 2 and v["targets"] == 2 for v in val.values())
    assert all(0.0 <= v["wilson95"][0] <= v["wilson95"][1] <= 1.0 for v in val.values())


def test_tune_pid_on_a_campaign_validates_on_held_out_flights(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    """``blimp tune pid --campaign SPEC --validate N`` flies N held-out flights with the initial and the tuned
    gains and writes ``OUT.json`` beside the ``[gcs.pid]`` table (it was silently ignored for the PID)."""
    import tomllib

    spec = tmp_path / "tiny.toml"
    spec.write_text(_toml({"campaign": {**TINY["campaign"], "controllers": ["pid"]}}))
    out = tmp_path / "pid.toml"
    assert main(["tune", "pid", "--campaign", str(spec), "--particles", "2", "--iterations", "1", "--flights", "1",
                 "--gains", "lateral.kp=1:8", "--validate", "2", "--workers", "1", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "held-out flights 1-2, initial: success" in said and "held-out flights 1-2, tuned: success" in said
    table = tomllib.loads(out.read_text())["gcs"]["pid"]
    assert 1.0 <= table["lateral"]["kp"] <= 8.0
    assert "# held-out initial: " in out.read_text()
    report = json.loads(out.with_suffix(".json").read_text())
    assert set(report["validation"]) == {"initial", "tuned"}
    assert all(v["flights"] == 2 for v in report["validation"].values())
