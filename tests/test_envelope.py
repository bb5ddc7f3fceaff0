"""The envelope: what the airframe holds in wind, and the station saying so (gcs.envelope)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from blimp.params import THESIS_BLIMP
from blimp.vehicle import FINNED_BLIMP
from blimp.wire import Advisory, decode, encode
from controllers.registry import build_controller
from gcs.envelope import Envelope, EnvelopeConfig, holdable_wind_m_s
from studies.harness import ScenarioResult, run_scenario
from studies.scenarios import ScenarioFamily, get_scenario

S = 1_000_000_000


def test_the_thesis_airframe_holds_about_2_2_m_s_and_the_finned_more() -> None:
    thesis = holdable_wind_m_s(THESIS_BLIMP)
    assert 2.0 <= thesis <= 2.3  # the first head wind without a trim within ±5 N (the gap up to ~2.9 m/s)
    assert holdable_wind_m_s(FINNED_BLIMP) > thesis


def test_wind_beyond_the_envelope_is_said_at_once_and_cleared_without_flicker() -> None:
    env = Envelope(EnvelopeConfig(holdable_wind_m_s=2.0), THESIS_BLIMP)
    first = env.update(0, (0.0, -1.0, 0.0), None, None, False)  # the first view is said, all clear
    assert first is not None and first.active == () and first.text == ""
    assert env.update(S // 2, (0.0, -1.0, 0.0), None, None, False) is None  # all clear and nothing new
    msg = env.update(1 * S, (0.0, -1.9, 0.0), None, None, False)  # 1.9 >= 0.9 × 2.0, before any flight
    assert isinstance(msg, Advisory) and msg.active == ("wind_beyond_envelope",)
    assert "1.9 m/s" in msg.text and "2.0 m/s" in msg.text
    assert decode(encode(msg)) == msg
    assert env.update(1 * S + S // 2, (0.0, -1.9, 0.0), None, None, False) is None  # repeated at 1 Hz only
    assert env.update(2 * S, (0.0, -1.9, 0.0), None, None, False) is not None
    held = env.update(3 * S, (0.0, -1.0, 0.0), None, None, False)  # below again: held for 3 s, worst named
    assert held is not None and held.active == ("wind_beyond_envelope",) and "1.9 m/s" in held.text
    cleared = env.update(6 * S, (0.0, -1.0, 0.0), None, None, False)
    assert cleared is not None and cleared.active == () and cleared.text == ""
    assert env.raised == 1


def test_off_the_reference_is_said_from_3_m_when_flying_only() -> None:
    env = Envelope(EnvelopeConfig(holdable_wind_m_s=2.0), THESIS_BLIMP)
    assert env.update(0, None, (0.0, 3.5, -2.0), (0.0, 0.0, -2.0), False).active == ()  # type: ignore[union-attr]
    msg = env.update(S, None, (0.0, 3.5, -2.0), (0.0, 0.0, -2.0), True)
    assert msg is not None and msg.active == ("off_reference",) and msg.off_reference_m == pytest.approx(3.5)
    assert "3.5 m" in msg.text
    assert math.isnan(msg.wind_m_s)


def test_bad_envelope_settings_name_the_field() -> None:
    with pytest.raises(ValueError, match="off_reference_m"):
        EnvelopeConfig(off_reference_m=0.0).validate()
    with pytest.raises(ValueError, match="wind_margin"):
        EnvelopeConfig(wind_margin=1.5).validate()


def test_the_station_says_so_before_the_wind_blows_it_5_m_off() -> None:
    """The real station (studies.harness) in a 4 m/s side wind it cannot hold: the advisory comes first."""
    family = get_scenario("station_wind")
    assert isinstance(family, ScenarioFamily)
    sc = next(m for m in family.members if m.name.endswith("from090_4mps"))
    r = run_scenario(sc, lambda p: build_controller("pid", p), controller_name="pid")
    assert isinstance(r, ScenarioResult)
    dist = r.position_error_m()
    assert float(np.max(dist)) > 5.0, "the scenario was meant to be beyond the envelope"
    t_off = float(r.t_s[np.argmax(dist > 5.0)])
    said = [e for e in r.station_summary["events"] if e["text"].startswith("advisory: ")]
    assert said, "the station never said anything"
    assert said[0]["stamp_ns"] * 1e-9 < t_off
    assert r.station_summary["advisories_raised"] >= 1


def test_the_dashboard_shows_a_raised_advisory_as_a_banner() -> None:
    from types import SimpleNamespace

    from web.app import Dashboard

    fake = SimpleNamespace(replay=None, config=SimpleNamespace(vehicle_id="blimp1"))
    adv = Advisory(0, ("off_reference",), "blown off: 3.4 m from the reference", 1.2, 2.2, 3.4)
    html_on = Dashboard._banner_html(fake, adv)  # type: ignore[arg-type]
    assert 'id="blimp-advisory"' in html_on and "blown off: 3.4 m" in html_on and "LIVE: blimp1" in html_on
    clear = Advisory(1, (), "", 1.2, 2.2, 0.5)
    assert 'id="blimp-advisory"' not in Dashboard._banner_html(fake, clear)  # type: ignore[arg-type]


def test_carried_away_from_the_target_is_said_before_5_m() -> None:
    env = Envelope(EnvelopeConfig(holdable_wind_m_s=2.0), THESIS_BLIMP)
    target = (0.0, 0.0, -2.0)
    assert env.update(0, None, (3.0, 0.0, -2.0), (3.0, 0.0, -2.0), True, target).active == ()  # type: ignore[union-attr]
    assert env.update(S, None, (4.4, 0.0, -2.0), (4.4, 0.0, -2.0), True, target) is None  # farther, but < 4.5 m
    msg = env.update(2 * S, None, (4.6, 0.0, -2.0), (4.0, 0.0, -2.0), True, target)
    assert msg is not None and msg.active == ("off_target",) and "4.6 m off" in msg.text
    env2 = Envelope(EnvelopeConfig(holdable_wind_m_s=2.0), THESIS_BLIMP)  # a 6 m leg: off only beyond 6.3 m
    assert env2.update(0, None, (6.0, 0.0, -2.0), (6.0, 0.0, -2.0), True, target).active == ()  # type: ignore[union-attr]
    assert env2.update(S, None, (6.2, 0.0, -2.0), (6.2, 0.0, -2.0), True, target) is None
    assert env2.update(2 * S, None, (6.4, 0.0, -2.0), (6.2, 0.0, -2.0), True, target) is not None


def test_a_hull_drifting_away_when_its_target_is_given_is_said_at_once() -> None:
    """A hull already carried downwind when its target becomes active: its distance at activation is no
    reference (the leg's slack would wait 0.3 m more), its speed away from the target is."""
    env = Envelope(EnvelopeConfig(holdable_wind_m_s=2.0), THESIS_BLIMP)
    target = (0.0, 0.0, -2.0)
    # 5.1 m off, drifting away at 2.3 m/s: said on the first tick with the target
    msg = env.update(0, None, (5.1, 0.0, -2.0), (5.1, 0.0, -2.0), True, target, (2.3, 0.0, 0.0))
    assert msg is not None and msg.active == ("off_target",)
    assert "5.1 m off" in msg.text and "moving away at 2.3 m/s" in msg.text
    # the same place, coming back towards the target (or drifting slower than 0.5 m/s): nothing to say
    for v in ((-1.0, 0.0, 0.0), (0.4, 0.0, 0.0), (0.0, 2.0, 0.0)):
        quiet = Envelope(EnvelopeConfig(holdable_wind_m_s=2.0), THESIS_BLIMP)
        first = quiet.update(0, None, (5.1, 0.0, -2.0), (5.1, 0.0, -2.0), True, target, v)
        assert first is not None and first.active == (), v
    # within off_target_m a drift is the flight's business (guidance's reference and off_reference watch it)
    near = Envelope(EnvelopeConfig(holdable_wind_m_s=2.0), THESIS_BLIMP)
    first = near.update(0, None, (4.0, 0.0, -2.0), (4.0, 0.0, -2.0), True, target, (2.3, 0.0, 0.0))
    assert first is not None and first.active == ()
