"""Flight modes of a simulated vehicle, as HEARTBEAT ``custom_mode`` values.

The heartbeat's ``base_mode`` always has ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`` set, plus
``MAV_MODE_FLAG_SAFETY_ARMED`` while armed. ``custom_mode`` is one of:

=====  ====================  =====  ===================  ===========================================
value  name                  armed  system_status        meaning
=====  ====================  =====  ===================  ===========================================
0      STANDBY               no     MAV_STATE_STANDBY    disarmed on the ground after boot
1      ARMED_IDLE (HOLD)     yes    MAV_STATE_ACTIVE     armed: rotor idle on the ground, or in the
                                                         air hovering under the built-in controller
                                                         (holding its position, or cruising at the
                                                         initial velocity when started in flight)
2      OFFBOARD_FORMATION    yes    MAV_STATE_ACTIVE     actuator setpoints (SET_ACTUATOR_CONTROL_TARGET)
                                                         from the agent are applied
3      FAILSAFE_HOLD         yes    MAV_STATE_CRITICAL   setpoints stopped: built-in controller holds
                                                         the position where the stream was lost
4      LANDED                no     MAV_STATE_STANDBY    disarmed on the ground after a landing
5      TAKEOFF               yes    MAV_STATE_ACTIVE     built-in climb to the takeoff altitude, then 1
6      LAND                  yes    MAV_STATE_ACTIVE     built-in descent, disarms on touchdown -> 4
=====  ====================  =====  ===================  ===========================================

Transitions (commands, see :mod:`vehicle_sim.flight`): arm 0/4 -> 1; NAV_TAKEOFF 1 -> 5 -> 1;
DO_SET_MODE(2) from 1/3/5 when airborne and setpoints flow -> 2; setpoint timeout 2 -> 3 (or 6 with
HF_FS_ACTION = 1); NAV_LAND or DO_SET_MODE(6) -> 6 -> 4; DO_SET_MODE(1) from any armed mode -> 1.
"""

from __future__ import annotations

from enum import IntEnum

from pymavlink.dialects.v20 import common as mavlink2


class Mode(IntEnum):
    """HEARTBEAT custom_mode of a heliform vehicle (table in the module docstring)."""

    STANDBY = 0
    ARMED_IDLE = 1
    OFFBOARD_FORMATION = 2
    FAILSAFE_HOLD = 3
    LANDED = 4
    TAKEOFF = 5
    LAND = 6

    @property
    def armed(self) -> bool:
        return self not in (Mode.STANDBY, Mode.LANDED)


#: Alias: ARMED_IDLE in the air is the built-in hold.
HOLD = Mode.ARMED_IDLE


def base_mode(mode: Mode) -> int:
    """HEARTBEAT base_mode flags for ``mode``."""
    flags = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if mode.armed:
        flags |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    return flags


def system_status(mode: Mode) -> int:
    """HEARTBEAT system_status (MAV_STATE) for ``mode``.

    Armed is ACTIVE on the ground too, as PX4 and ArduPilot report it: MAV_STATE_ACTIVE means "motors
    engaged", and a ground station that waits for STANDBY before touching a vehicle must not take an armed
    rotor for a safe one.
    """
    if mode == Mode.FAILSAFE_HOLD:
        return mavlink2.MAV_STATE_CRITICAL
    if not mode.armed:
        return mavlink2.MAV_STATE_STANDBY
    return mavlink2.MAV_STATE_ACTIVE


def landed_state(mode: Mode, landed: bool) -> int:
    """EXTENDED_SYS_STATE landed_state (MAV_LANDED_STATE)."""
    if mode == Mode.TAKEOFF:
        return mavlink2.MAV_LANDED_STATE_TAKEOFF
    if mode == Mode.LAND and not landed:
        return mavlink2.MAV_LANDED_STATE_LANDING
    return mavlink2.MAV_LANDED_STATE_ON_GROUND if landed else mavlink2.MAV_LANDED_STATE_IN_AIR
