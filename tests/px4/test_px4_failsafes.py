"""The failsafes whose trigger the real PX4 owns, on one agent flying one PX4 v1.16 SITL:

- offboard loss: the agent stops sending (its whole process is stopped, MAVSDK's re-sending
  thread with it); PX4 must leave OFFBOARD by itself, and take the setpoints back when they
  return (PX4 v1.16's fallback is not latched; the stub does the same);
- link loss: the autopilot goes silent (the PX4 process is stopped); the agent must judge the
  link lost, stop commanding and leave the vehicle to PX4, whose own failsafe takes over once
  it runs again.

PX4's modes are read on its GCS link by an independent client, not taken from the agent.
"""

from __future__ import annotations

import os
import signal
import time

import pytest

from tests.px4.px4_sitl import OFFBOARD_MAIN_MODE, GcsProbe, end_agent, start_agent

pytestmark = [pytest.mark.px4, pytest.mark.slow]

ALTITUDE_M = 1.5
# COM_OF_LOSS_T (1 s in v1.16) plus the heartbeat that shows the new mode (1 Hz) and a margin
# for a loaded machine
PX4_LEAVES_OFFBOARD_WITHIN_S = 5.0
LINK_LOST_WITHIN_S = 1.5 + 3.0     # failsafe.link_lost_s plus a margin for a loaded machine


def _fly_offboard(px4, tmp_path):
    probe = GcsProbe(px4.gcs_port)
    agent, out = start_agent(px4, tmp_path, ALTITUDE_M)
    out.wait_for("offboard: flying the control law", 150)
    deadline = time.monotonic() + 10
    while probe.main_mode != OFFBOARD_MAIN_MODE and time.monotonic() < deadline:
        time.sleep(0.1)
    assert probe.main_mode == OFFBOARD_MAIN_MODE, f"PX4 main mode {probe.main_mode}:\n{out.text()}"
    time.sleep(3.0)   # flying the law
    return probe, agent, out


def test_px4_holds_when_the_agent_stops_sending_and_gives_it_back_when_it_resumes(px4, tmp_path):
    """PX4 v1.16's failsafe framework acts while the condition lasts and then returns to the
    mode the user chose: setpoints that come back put the vehicle back in OFFBOARD. So an
    agent that was only late (its process stopped, here) flies on, and lands when told."""
    probe, agent, out = _fly_offboard(px4, tmp_path)
    try:
        os.killpg(agent.pid, signal.SIGSTOP)
        t_stop = time.monotonic()
        while probe.main_mode == OFFBOARD_MAIN_MODE and time.monotonic() - t_stop < PX4_LEAVES_OFFBOARD_WITHIN_S:
            time.sleep(0.05)
        left_after = time.monotonic() - t_stop
        took_over = probe.main_mode
        os.killpg(agent.pid, signal.SIGCONT)
        t_cont = time.monotonic()
        assert took_over != OFFBOARD_MAIN_MODE, \
            f"PX4 still in OFFBOARD {left_after:.1f} s after the setpoints stopped"
        while probe.main_mode != OFFBOARD_MAIN_MODE and time.monotonic() - t_cont < PX4_LEAVES_OFFBOARD_WITHIN_S:
            time.sleep(0.05)
        back_after = time.monotonic() - t_cont
        assert probe.main_mode == OFFBOARD_MAIN_MODE, \
            f"PX4 did not return to OFFBOARD (modes {probe.modes}):\n{out.text()}"
        time.sleep(2.0)
        os.killpg(agent.pid, signal.SIGTERM)
        out.wait_for("landed and disarmed", 60)
        assert agent.wait(30) == 0
        print(f"\nPX4 left OFFBOARD for main mode {took_over} {left_after:.2f} s after the agent "
              f"stopped, and was back in OFFBOARD {back_after:.2f} s after it resumed")
    finally:
        probe.close()
        end_agent(agent)


def test_the_agent_lets_go_when_px4_goes_silent_and_px4_takes_over_when_it_is_back(px4, tmp_path):
    """A silent autopilot is not ours any more: the agent judges the link lost, stops
    commanding and ends; the PX4 that comes back finds no setpoints and falls back by itself."""
    probe, agent, out = _fly_offboard(px4, tmp_path)
    try:
        px4.pause()
        t_pause = time.monotonic()
        try:
            line = out.wait_for("autopilot link lost", LINK_LOST_WITHIN_S + 5.0)
            judged_after = time.monotonic() - t_pause
            out.wait_for("not commanding any more", 5)
            agent.wait(30)
        finally:
            px4.resume()
        t_back = time.monotonic()
        assert judged_after < LINK_LOST_WITHIN_S, f"link judged lost only after {judged_after:.1f} s"
        assert "failsafe: STOP" in out.text(), out.text()
        while (probe.main_mode in (None, OFFBOARD_MAIN_MODE)
               and time.monotonic() - t_back < PX4_LEAVES_OFFBOARD_WITHIN_S + 5.0):
            time.sleep(0.05)
        assert probe.main_mode not in (None, OFFBOARD_MAIN_MODE), \
            f"PX4 still in OFFBOARD after it came back to no setpoints (modes {probe.modes})"
        print(f"\nlink judged lost {judged_after:.2f} s after PX4 went silent ({line.strip()}); "
              f"PX4 back: main mode {probe.main_mode} after {time.monotonic() - t_back:.2f} s")
    finally:
        probe.close()
        end_agent(agent)
