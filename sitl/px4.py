"""PX4 vocabulary the stub speaks: custom modes, base-mode flags, navigation states.

From PX4's ``src/modules/commander/px4_custom_mode.h``: HEARTBEAT.custom_mode is
``(main_mode << 16) | (sub_mode << 24)``; MAVSDK and pymavlink decode it that way.
"""

from __future__ import annotations

import enum

__all__ = ["Main", "AutoSub", "NavState", "custom_mode", "base_mode", "nav_state_from_custom",
           "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED", "MAV_MODE_FLAG_SAFETY_ARMED"]

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MAV_MODE_FLAG_SAFETY_ARMED = 128


class Main(enum.IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class AutoSub(enum.IntEnum):
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9


class NavState(enum.Enum):
    """The navigation states the stub flies (a subset of PX4's vehicle_status.nav_state)."""

    POSCTL = (Main.POSCTL, 0)
    ALTCTL = (Main.ALTCTL, 0)
    OFFBOARD = (Main.OFFBOARD, 0)
    TAKEOFF = (Main.AUTO, AutoSub.TAKEOFF)
    LOITER = (Main.AUTO, AutoSub.LOITER)
    RTL = (Main.AUTO, AutoSub.RTL)
    LAND = (Main.AUTO, AutoSub.LAND)

    @property
    def main(self) -> int:
        return int(self.value[0])

    @property
    def sub(self) -> int:
        return int(self.value[1])

    @property
    def is_auto(self) -> bool:
        return self.value[0] == Main.AUTO


def custom_mode(nav: NavState) -> int:
    """HEARTBEAT.custom_mode of a navigation state (px4_custom_mode.h layout)."""
    return (nav.main << 16) | (nav.sub << 24)


def base_mode(nav: NavState, armed: bool) -> int:
    """HEARTBEAT.base_mode as a PX4 v1.16 SIH sends it (0x1d disarmed in AUTO, 0x91 armed in OFFBOARD)."""
    flags = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if nav.is_auto:
        flags |= MAV_MODE_FLAG_AUTO_ENABLED | MAV_MODE_FLAG_GUIDED_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
    elif nav is NavState.OFFBOARD:
        flags |= MAV_MODE_FLAG_STABILIZE_ENABLED
    elif nav is NavState.POSCTL:
        flags |= MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED | MAV_MODE_FLAG_GUIDED_ENABLED
    else:
        flags |= MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
    if armed:
        flags |= MAV_MODE_FLAG_SAFETY_ARMED
    return flags


class ModeNotFlown(Exception):
    """A PX4 mode that exists but that the stub does not fly (mission, manual, acro, ...)."""


def nav_state_from_custom(main: int, sub: int) -> NavState:
    """The state a DO_SET_MODE (custom main, sub) asks for; raises ModeNotFlown / ValueError."""
    if main == Main.AUTO:
        by_sub = {AutoSub.TAKEOFF: NavState.TAKEOFF, AutoSub.LOITER: NavState.LOITER,
                  AutoSub.RTL: NavState.RTL, AutoSub.LAND: NavState.LAND}
        try:
            return by_sub[AutoSub(sub)]
        except (ValueError, KeyError):
            raise ModeNotFlown(f"AUTO sub-mode {sub}") from None
    by_main = {Main.POSCTL: NavState.POSCTL, Main.ALTCTL: NavState.ALTCTL, Main.OFFBOARD: NavState.OFFBOARD}
    try:
        return by_main[Main(main)]
    except ValueError:
        raise ValueError(f"custom main mode {main} does not exist in PX4") from None
    except KeyError:
        raise ModeNotFlown(f"main mode {Main(main).name}") from None
