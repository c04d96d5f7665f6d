"""Builds the real edges for a DroneConfig and runs the agent (``companion run``)."""

from __future__ import annotations

import logging

from companion.app.agent import Agent
from companion.app.pose import AutopilotPose
from companion.app.records import FlightRecorder
from companion.app.sdnotify import SystemdNotifier
from companion.config import DroneConfig

log = logging.getLogger("companion.app")


async def run_agent(cfg: DroneConfig, scenario) -> int:
    from companion.app.mesh_adapter import ZenohMeshPort
    from companion.flight import MavsdkFlight

    # With the autopilot's own position, its local NED is placed in the world by its EKF
    # origin; with mocap, PX4 fuses the mocap frame, so its local NED is the world already.
    world_origin = cfg.world_origin if cfg.pose_source == "autopilot" else None
    flight = MavsdkFlight(cfg.autopilot_url, cfg.system_id, rate_hz=cfg.rate_hz, world_origin=world_origin,
                          hold_lead_m=cfg.hold_lead_m)
    if cfg.pose_source == "mocap":
        from companion.app.pose import MocapPose

        pose = MocapPose(cfg, flight)
    else:
        pose = AutopilotPose(flight)
    mesh = ZenohMeshPort(cfg)
    recorder = None
    if cfg.records_dir is not None:
        recorder = FlightRecorder(cfg.records_dir, cfg.swarm_name, cfg.agent_id, metadata={
            "config": str(cfg.path), "scenario": str(scenario.path), "name": cfg.name,
            "slot": str(cfg.slot), "rate_hz": str(cfg.rate_hz)})
        log.info("flight record: %s", recorder.path)
    agent = Agent(cfg, scenario, flight, mesh, pose, SystemdNotifier(), recorder)
    return await agent.run()
