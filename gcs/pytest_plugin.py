"""A pytest plugin: the ``sitl_fleet`` fixture — a SITL fleet from a mission, torn down even on failure.

Load it with ``pytest_plugins = ["gcs.pytest_plugin"]`` in your top-level ``conftest.py`` (or ``-p
gcs.pytest_plugin``; an installed heliform registers it as the ``heliform`` pytest11 entry point).
Choose the mission with a marker, or parametrise the fixture indirectly::

    @pytest.mark.sitl_mission("missions/pair.yaml")
    def test_pair_holds_formation(sitl_fleet):
        sitl_fleet.upload()
        sitl_fleet.start()
        sitl_fleet.wait_for_formation(tolerance_m=0.2, tolerance_rad=0.1, timeout_s=30)
        sitl_fleet.formation("echelon")

    @pytest.mark.parametrize("sitl_fleet", ["a.yaml", "b.yaml"], indirect=True)
    def test_each(sitl_fleet): ...

The handle's methods are blocking: the fleet's ground station runs on an event loop in a background
thread (so its link health stays fresh between calls). ``sitl_fleet.call(fn)`` runs ``await fn(fleet)``
on that loop with the underlying async :class:`gcs.sitl.SitlFleet` (``fleet.client`` is the full
:class:`gcs.fleet.FleetClient`). Logs of every process are in ``sitl_fleet.run_dir``.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import threading
from collections.abc import Awaitable, Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import pytest

from .sitl import SitlFleet

T = TypeVar("T")


class _LoopThread:
    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, name="heliform-gcs", daemon=True)
        self.thread.start()

    def run(self, coro: Awaitable[T], timeout_s: float | None = None) -> T:
        fut: concurrent.futures.Future[T] = asyncio.run_coroutine_threadsafe(coro, self.loop)  # type: ignore[arg-type]
        return fut.result(timeout_s)

    def stop(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(timeout=10)
        self.loop.close()


class FleetHandle:
    """Blocking view of a :class:`gcs.sitl.SitlFleet` (see the module docstring)."""

    def __init__(self, fleet: SitlFleet, loop: _LoopThread) -> None:
        self.fleet = fleet
        self._loop = loop

    def call(self, fn: Callable[[SitlFleet], Awaitable[T]], timeout_s: float | None = 120.0) -> T:
        """``await fn(fleet)`` on the ground station's loop; returns its result."""
        return self._loop.run(fn(self.fleet), timeout_s)

    @property
    def sysids(self) -> list[int]:
        return self.fleet.sysids

    @property
    def run_dir(self) -> Path:
        return self.fleet.run.run_dir

    @property
    def gcs_port(self) -> int:
        return self.fleet.gcs_port

    @property
    def zenoh_endpoints(self) -> list[str]:
        return self.fleet.zenoh_endpoints

    def vehicle(self, sysid: int) -> Any:
        """The GCS's :class:`gcs.link.VehicleHealth` of ``sysid`` (mode, armed, position, loss ...)."""
        return self.fleet.client.vehicles[sysid]

    def upload(self) -> None:
        self.call(lambda f: f.upload())

    def start(self, lead_s: float = 2.0) -> int:
        return self.call(lambda f: f.start(lead_s))

    def formation(self, name: str, lead_s: float = 1.0, transition_s: float = float("nan")) -> int:
        return self.call(lambda f: f.formation(name, lead_s, transition_s))

    def hold(self) -> None:
        self.call(lambda f: f.hold())

    def land(self) -> None:
        self.call(lambda f: f.land())

    def command(self, command: int, params: list[float], component: int = 1) -> dict[int, str]:
        """COMMAND_LONG to every vehicle; returns {sysid: reason} for those that did not accept."""
        return self.call(lambda f: f.client.command_all(command, params, f.sysids, component))

    def forward_to(self, port: int) -> None:
        self.call(lambda f: f.forward_to(port))

    def agents(self) -> Any:
        return self.call(_agents)

    def wait_for_formation(
        self,
        tolerance_m: float = 0.2,
        tolerance_rad: float = 0.1,
        timeout_s: float = 30.0,
        formation: str | None = None,
        hold_s: float = 0.0,
    ) -> dict[int, dict[str, float]]:
        return self.call(
            lambda f: f.wait_for_formation(tolerance_m, tolerance_rad, timeout_s, formation, hold_s),
            timeout_s + 30.0,
        )


async def _agents(f: SitlFleet) -> Any:
    return f.agents()


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "sitl_mission(path): the mission file the sitl_fleet fixture brings up (heliform)"
    )


@pytest.fixture
def sitl_fleet(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[FleetHandle]:
    """A SITL fleet (vehicle + agent process per helicopter) from the ``sitl_mission`` marker's mission
    (or the indirect parameter), with a connected ground station; stopped after the test, pass or fail."""
    mission = getattr(request, "param", None)
    if mission is None:
        marker = request.node.get_closest_marker("sitl_mission")
        if marker is None or not marker.args:
            pytest.fail("sitl_fleet needs @pytest.mark.sitl_mission(PATH) or an indirect parameter")
        mission = marker.args[0]
    path = Path(mission)
    if not path.is_absolute():
        path = Path(request.config.rootpath) / path
    loop = _LoopThread()
    fleet: SitlFleet | None = None
    try:
        fleet = loop.run(SitlFleet.up(path, tmp_path / "fleet"), timeout_s=180)
        yield FleetHandle(fleet, loop)
    finally:
        if fleet is not None:
            loop.run(_close(fleet), timeout_s=60)
        loop.stop()


async def _close(fleet: SitlFleet) -> None:
    fleet.close()
