"""Where the virtual vehicles start, and what else the virtual OptiTrack sees.

Three sources, one result (:class:`Layout`):
- ``--vehicles N``: a row along world y, ``spacing`` metres apart, starting at the origin;
- ``--scenario FILE``: a scenario (``companion.scenario``): its start positions, its
  dynamics (lag, delay), its obstacles and target as mocap bodies;
- ``--vehicles-file FILE``: YAML ``vehicles: [{start: [x, y] | [x, y, z], dynamics: {...},
  params: {PX4_NAME: value}, name: str, autopilot: {...}}, ...]``, optional ``obstacles: [[x, y], ...]`` and
  ``target: [x, y]``: per-vehicle dynamics and parameters (a heterogeneous swarm). The
  dynamics keys are :class:`~sitl.dynamics.DynamicsSpec`'s: ``model``, ``lag_s``, ``delay_s``
  (command delay), ``sense_delay_s`` (sensing delay), ``accel_limit``, ``noise_std``, ``seed``.
  The autopilot keys are :class:`~sitl.profile.AutopilotProfile`'s (``timings: px4``,
  ``heartbeat_on_change``, ``acks_to_sender``, ``gps_height_noise_m``, ``ekf_position_noise_m``,
  ``ekf_velocity_noise_mps``, ``streams``), on top of the command line's.

Every source takes ``autopilot``: the profile of every vehicle (a vehicles file's own
``autopilot`` keys go on top of it).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace

import yaml

from companion.errors import ConfigError

from .dynamics import DynamicsSpec
from .params import PX4_PARAMS
from .profile import AutopilotProfile
from .vehicle import VehicleConfig

__all__ = ["Layout", "row_layout", "scenario_layout", "file_layout"]


@dataclass(frozen=True)
class Layout:
    vehicles: tuple[VehicleConfig, ...]
    obstacles: tuple[tuple[float, float], ...] = ()   # world (x, y) [m]
    target: tuple[float, float] | None = None
    source: str = ""


def _finite_point(file: str, key: str, value, dims=(2, 3)) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) not in dims:
        raise ConfigError(file, key, f"expected a list of {' or '.join(map(str, dims))} numbers [m], got {value!r}")
    try:
        pt = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(file, key, f"expected numbers, got {value!r}") from None
    if not all(math.isfinite(v) for v in pt):
        raise ConfigError(file, key, f"coordinates must be finite, got {value!r}")
    return pt


def row_layout(count: int, spacing_m: float = 1.0, dynamics: DynamicsSpec | None = None,
               params: dict | None = None, autopilot: AutopilotProfile | None = None) -> Layout:
    if count < 1:
        raise ValueError(f"--vehicles must be >= 1, got {count}")
    if count > 254:
        raise ValueError("at most 254 vehicles (MAVLink system ids 1..254)")
    dyn = dynamics or DynamicsSpec()
    ap = autopilot or AutopilotProfile()
    vs = tuple(VehicleConfig(index=i, start=(0.0, i * spacing_m, 0.0), dynamics=dyn, params=dict(params or {}),
                             autopilot=ap) for i in range(count))
    return Layout(vs, source=f"{count} vehicles in a row")


def scenario_layout(path: str, dynamics: DynamicsSpec | None = None, params: dict | None = None,
                    override: frozenset[str] = frozenset(), autopilot: AutopilotProfile | None = None) -> Layout:
    """The scenario's vehicles. Their dynamics are the scenario's (lag, delay), except the
    ``dynamics`` fields named in ``override``, which the caller set on purpose (``sitl
    --scenario F --delay-s 0.3``: the same world with slower vehicles)."""
    from companion.scenario import load_scenario   # H2's loader; raises ConfigError

    sc = load_scenario(path)
    base = dynamics or DynamicsSpec()
    lag = float(sc.dynamics.lag_s)
    from_scenario = {"model": "first_order" if lag > 0 else "single_integrator",
                     "lag_s": lag if lag > 0 else base.lag_s, "delay_s": float(sc.dynamics.delay_s)}
    dyn = replace(base, **{k: v for k, v in from_scenario.items() if k not in override})
    starts = sc.start_positions()
    vs = tuple(VehicleConfig(index=i, start=(float(p[0]), float(p[1]), 0.0), dynamics=dyn,
                             params=dict(params or {}), autopilot=autopilot or AutopilotProfile())
               for i, p in enumerate(starts))
    obstacles = tuple((float(o.at[0]), float(o.at[1])) for o in sc.obstacles)
    target = (float(sc.target[0]), float(sc.target[1]))
    return Layout(vs, obstacles, target, source=f"scenario {sc.name} ({path})")


def file_layout(path: str, dynamics: DynamicsSpec | None = None, params: dict | None = None,
                autopilot: AutopilotProfile | None = None) -> Layout:
    file = os.fspath(path)
    try:
        with open(file, encoding="utf-8") as f:
            doc = yaml.safe_load(f)
    except FileNotFoundError:
        raise ConfigError(file, "<root>", "file not found") from None
    except yaml.YAMLError as e:
        raise ConfigError(file, "<root>", f"not valid YAML: {e}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("vehicles"), list) or not doc["vehicles"]:
        raise ConfigError(file, "vehicles", "expected a non-empty list of vehicles")
    known_params = {p.name for p in PX4_PARAMS}
    vs = []
    for i, v in enumerate(doc["vehicles"]):
        key = f"vehicles[{i}]"
        if not isinstance(v, dict):
            raise ConfigError(file, key, "expected a mapping with start, dynamics, params, name, autopilot")
        extra = set(v) - {"start", "dynamics", "params", "name", "autopilot"}
        if extra:
            raise ConfigError(file, key, f"unknown keys {sorted(extra)}")
        start = _finite_point(file, f"{key}.start", v.get("start"))
        start3 = start if len(start) == 3 else (*start, 0.0)
        dyn = dynamics or DynamicsSpec()
        if v.get("dynamics") is not None:
            try:
                dyn = DynamicsSpec.from_dict({**{k: getattr(dyn, k) for k in ("model", "lag_s", "delay_s",
                                                                              "sense_delay_s", "accel_limit",
                                                                              "noise_std")},
                                              **v["dynamics"]})
            except (TypeError, ValueError) as e:
                raise ConfigError(file, f"{key}.dynamics", str(e)) from None
        p = dict(params or {})
        for name, value in (v.get("params") or {}).items():
            if name not in known_params:
                raise ConfigError(file, f"{key}.params.{name}", f"parameter unknown to the stub; known: "
                                  f"{sorted(known_params)}")
            p[name] = value
        ap = autopilot or AutopilotProfile()
        if v.get("autopilot") is not None:
            if not isinstance(v["autopilot"], dict):
                raise ConfigError(file, f"{key}.autopilot", f"expected a mapping, got {v['autopilot']!r}")
            try:
                ap = AutopilotProfile.from_dict(v["autopilot"], ap)
            except (TypeError, ValueError) as e:
                raise ConfigError(file, f"{key}.autopilot", str(e)) from None
        vs.append(VehicleConfig(index=i, start=start3, dynamics=dyn, params=p, name=str(v.get("name", "")),
                                autopilot=ap))
    obstacles = tuple(_finite_point(file, f"obstacles[{j}]", o, (2,)) for j, o in enumerate(doc.get("obstacles") or []))
    target = _finite_point(file, "target", doc["target"], (2,)) if doc.get("target") is not None else None
    return Layout(tuple(vs), obstacles, target, source=f"vehicles file {file}")
