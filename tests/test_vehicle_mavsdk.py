"""A real MAVSDK 4 ground station (in-process core) against a running vehicle process."""

from __future__ import annotations

import asyncio
import math

import pytest

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.ftp import FtpAsync, FtpError  # noqa: E402
from mavsdk.asyncio.plugins.info import InfoAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.mission_raw.mission_raw import MissionItem  # noqa: E402

SYS = 7
UID = 0x1234_5678_9ABC_DEF0
MAV_CMD_USER_1 = 31010
MAV_FRAME_MISSION = 2


async def _first(agen, cond=lambda _x: True, timeout_s: float = 10.0):
    """The first item of an async generator satisfying ``cond``, within a deadline; closes the generator."""

    async def run():
        async for item in agen:
            if cond(item):
                return item
        raise AssertionError("stream ended")

    try:
        return await asyncio.wait_for(run(), timeout_s)
    finally:
        await agen.aclose()


async def _session(port: int) -> None:
    Mavsdk, Configuration, ComponentType = (
        mavsdk_asyncio.Mavsdk,
        mavsdk_asyncio.Configuration,
        mavsdk_asyncio.ComponentType,
    )
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        s = await m.first_autopilot(timeout_s=15)
        assert s is not None, "MAVSDK saw no autopilot"
        tel, info, par, mr, act = (
            TelemetryAsync(s),
            InfoAsync(s),
            ParamAsync(s),
            MissionRawAsync(s),
            ActionAsync(s),
        )

        pos = await _first(tel.subscribe_position())
        assert abs(pos.latitude_deg - 47.397742) < 1e-5 and abs(pos.longitude_deg - 8.545594) < 1e-5
        assert abs(pos.absolute_altitude_m - 488.0) < 0.1 and abs(pos.relative_altitude_m) < 0.1
        att = await _first(tel.subscribe_attitude_euler())
        assert abs(att.roll_deg) < 1e-3 and abs(att.yaw_deg - 30.0) < 0.01  # --init-yaw 0.5236 rad
        health = await _first(
            tel.subscribe_health(),
            lambda h: h.is_armable and h.is_home_position_ok and h.is_global_position_ok,
        )
        assert health.is_gyrometer_calibration_ok and health.is_accelerometer_calibration_ok
        assert health.is_local_position_ok

        ident = await info.get_identification()
        assert ident.legacy_uid == UID
        version = await info.get_version()
        assert (version.flight_sw_major, version.flight_sw_minor) == (0, 1)

        assert await par.get_param_int("HF_SYSID") == SYS
        assert abs(await par.get_param_float("HF_SP_TIMEOUT") - 0.5) < 1e-6
        await par.set_param_int("HF_FS_ACTION", 1)
        assert await par.get_param_int("HF_FS_ACTION") == 1
        all_params = await par.get_all_params()
        assert {"HF_SYSID", "HF_FS_ACTION", "HF_MIS_ID"} <= {p.name for p in all_params.int_params}
        assert {"HF_SP_TIMEOUT", "HF_ODOM_HZ"} <= {p.name for p in all_params.float_params}

        # MAVLink FTP: no files, said at once (NAK FileNotFound), not a timeout.
        with pytest.raises(FtpError) as ftp_error:
            await FtpAsync(s).list_directory("/")
        assert "FILE_DOES_NOT_EXIST" in str(ftp_error.value)

        items = [
            MissionItem(
                seq=i,
                frame=MAV_FRAME_MISSION,
                command=MAV_CMD_USER_1 + (i % 5),
                current=int(i == 0),
                autocontinue=1,
                param1=float(i),
                param2=math.nan,
                param3=0.5,
                param4=-1.0,
                x=100 * i,
                y=-i,
                z=math.nan,
                mission_type=0,
            )
            for i in range(6)
        ]
        await mr.upload_mission(items)
        got = await mr.download_mission()
        assert [g.command for g in got] == [it.command for it in items]
        assert [g.x for g in got] == [it.x for it in items]
        assert all(math.isnan(g.param2) and math.isnan(g.z) for g in got) and got[3].param1 == 3.0
        assert await par.get_param_int("HF_MIS_ID") != 0

        await act.arm()
        await _first(tel.subscribe_armed(), lambda a: a)
        await act.set_takeoff_altitude(2.0)
        await act.takeoff()
        await _first(tel.subscribe_position(), lambda p: p.relative_altitude_m > 1.5, timeout_s=15)
        await _first(tel.subscribe_in_air(), lambda a: a)
        await act.land()
        await _first(tel.subscribe_armed(), lambda a: not a, timeout_s=20)


def test_mavsdk_ground_station(vehicle_factory):
    veh = vehicle_factory(SYS, "--uid", hex(UID), "--init-yaw", "0.5235987756")
    port = veh.gcs.port
    veh.gcs.close()  # hand the GCS port over to MAVSDK
    asyncio.run(asyncio.wait_for(_session(port), 90))
    assert veh.proc.poll() is None
