"""The on-disk figure cache (blimp.figure_cache): trims read back bit for bit, misses on any change, never wrong."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from blimp import figure_cache
from blimp.linearize import hover_trim, wind_trim
from blimp.model import AirshipModel
from blimp.params import FINNED_BLIMP, THESIS_BLIMP
from gcs.envelope import holdable_wind_m_s


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setattr(figure_cache, "_directory", tmp_path / "figures")
    return tmp_path / "figures"


def _no_solver(monkeypatch: pytest.MonkeyPatch) -> None:
    import scipy.optimize

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("solved although the figure was cached")

    monkeypatch.setattr(scipy.optimize, "least_squares", refuse)


def test_off_by_default_in_a_library(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(figure_cache, "_directory", None)
    hover_trim(AirshipModel())
    assert figure_cache.lookup(figure_cache.key("trim", {})) is None
    figure_cache.store("trim-x", {"a": 1.0})  # a no-op, not an error


def test_a_cached_trim_is_the_solved_one_bit_for_bit(cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    model = AirshipModel()
    solved = hover_trim(model, altitude_m=1.0)
    assert len(list(cache.glob("trim-*.json"))) == 1
    _no_solver(monkeypatch)
    again = hover_trim(AirshipModel(), altitude_m=1.0)
    for name in ("x", "u", "x_dot"):
        assert getattr(again, name).tobytes() == getattr(solved, name).tobytes()
    assert (again.residual, again.ok) == (solved.residual, solved.ok)
    # the hover trim: -1.77 N of 1.85 N net weight
    assert solved.ok and abs(solved.u[2] + THESIS_BLIMP.net_weight_n) < 0.1


def test_any_input_or_airframe_change_misses(cache: Path) -> None:
    hover_trim(AirshipModel(), altitude_m=1.0)
    hover_trim(AirshipModel(), altitude_m=1.5)
    hover_trim(AirshipModel(FINNED_BLIMP), altitude_m=1.0)
    wind_trim(AirshipModel(), (-1.0, 0.0, 0.0))
    assert len(list(cache.glob("trim-*.json"))) == 4


def test_a_failed_trim_is_cached_as_failed(cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ValueError, match="no trim holds"):
        wind_trim(AirshipModel(), (-2.5, 0.0, 0.0))  # beyond the thesis airframe's envelope (2.16 m/s)
    _no_solver(monkeypatch)
    with pytest.raises(ValueError, match="no trim holds"):
        wind_trim(AirshipModel(), (-2.5, 0.0, 0.0))


def test_holdable_wind_is_the_same_figure_with_and_without_the_cache(cache: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    scan = holdable_wind_m_s.__wrapped__  # past the in-process lru_cache
    monkeypatch.setattr(figure_cache, "_directory", None)
    without = scan(THESIS_BLIMP)
    monkeypatch.setattr(figure_cache, "_directory", cache)
    first = scan(THESIS_BLIMP)
    _no_solver(monkeypatch)
    assert scan(THESIS_BLIMP) == first == without == 2.16


def test_a_corrupt_entry_is_solved_again_and_an_unwritable_dir_only_stores_nothing(
        cache: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    solved = hover_trim(AirshipModel())
    (entry,) = cache.glob("trim-*.json")
    entry.write_text('{"x": [1.0, "broken"')
    assert np.array_equal(hover_trim(AirshipModel()).u, solved.u)
    entry.write_text('{"x": "not a list"}')
    assert np.array_equal(hover_trim(AirshipModel()).u, solved.u)
    blocked = tmp_path / "a-file"
    blocked.write_text("")
    monkeypatch.setattr(figure_cache, "_directory", blocked / "figures")  # under a file: cannot be created
    assert np.array_equal(hover_trim(AirshipModel()).u, solved.u)


def test_default_dir_follows_the_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("BLIMP_CACHE_DIR", str(tmp_path / "b"))
    assert figure_cache.default_dir() == tmp_path / "b"
    monkeypatch.delenv("BLIMP_CACHE_DIR")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "n"))
    assert figure_cache.default_dir() == tmp_path / "n" / "blimp-figures"
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert figure_cache.default_dir() == tmp_path / "x" / "blimp"
