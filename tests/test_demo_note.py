"""``heliform demo``'s reading of a saturated flight: the table's errors are then the machine's."""

from __future__ import annotations

from pathlib import Path

from heliform.demo import saturation_note


def test_a_saturated_flight_is_explained_under_the_table() -> None:
    doc = {
        "machine_saturated": True,
        "machine_busy_share_peak": 0.96,
        "machine_steal_share_peak": 0.63,
        "vehicles": {"1": {"deadline_miss_fraction": 0.213}, "2": {"deadline_miss_fraction": 0.05}},
    }
    note = saturation_note(doc, Path("examples/paper-cube.yaml"))
    assert note is not None
    assert "up to 96% of its cores busy, 63% of them taken by the hypervisor (steal)" in note
    assert "missed up to 21% of their control deadlines" in note
    assert note.endswith("heliform fleet up examples/paper-cube.yaml --speed 0.5")


def test_a_flight_that_fit_the_machine_needs_no_note() -> None:
    quiet = {"machine_saturated": False, "machine_steal_share_peak": 0.4, "vehicles": {}}
    assert saturation_note(quiet, Path("m.yaml")) is None
    no_steal = {"machine_saturated": True, "machine_busy_share_peak": 0.99, "vehicles": {}}
    assert "hypervisor" not in (saturation_note(no_steal, Path("m.yaml")) or "")


def test_a_flight_starved_by_the_hypervisor_is_explained_too() -> None:
    doc = {
        "machine_saturated": False,
        "machine_stolen": True,
        "machine_busy_share_peak": 0.87,
        "machine_steal_share_peak": 0.42,
        "vehicles": {"4": {"deadline_miss_fraction": 0.34}},
    }
    note = saturation_note(doc, Path("examples/line-4.yaml"))
    assert note is not None and "starved in flight (the hypervisor took up to 42% of its cores)" in note
    assert "missed up to 34% of their control deadlines" in note
