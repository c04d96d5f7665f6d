"""Fly a scenario with `companion swarm` (SITL + one agent process per drone) and compare the
formation centroid's path with the simulator's for the same scenario (no perturbation).

    scripts/swarm-vs-sim                                   # thesis test 1, six agents
    python -m companion.swarm.compare ...                  # the same
    scripts/swarm-vs-sim configs/scenarios/lab-1.yaml --mocap-agents 2

Prints the wall times (launch -> start -> every agent offboard -> located) and how far the
SITL centroid stayed from the simulated one, max and mean [m]: as a path (nearest point,
timing ignored), at equal times after offboard, and at equal times after the best time shift. Exit code: that of `companion swarm`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from companion.errors import ConfigError
from companion.scenario import load_scenario
from companion.sim.engine import simulate
from companion.swarm.cli import run_swarm
from companion.swarm.launcher import DEFAULT_SCENARIO, SwarmOptions
from companion.swarm.table import LiveDisplay
from companion.swarm.trajectory import best_time_shift, centroid_path, path_distance


def main() -> int:
    ap = argparse.ArgumentParser(prog="scripts/swarm-vs-sim", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario", nargs="?", type=Path, default=DEFAULT_SCENARIO)
    ap.add_argument("--mocap-agents", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=90.0, help="mission time limit [s]")
    ap.add_argument("--json", action="store_true", help="print the numbers as one JSON object")
    args = ap.parse_args()

    t0 = time.monotonic()
    try:
        result = run_swarm(SwarmOptions(scenario_path=args.scenario, mocap_agents=args.mocap_agents,
                                        timeout_s=args.timeout), display=LiveDisplay(sys.stderr))
    except ConfigError as exc:
        print(exc, file=sys.stderr)
        return 2
    wall = time.monotonic() - t0
    sc = load_scenario(args.scenario)
    ref = simulate(dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, perturbation=0.0, trials=1)),
                   trials=1, seed=0)
    out = {
        "scenario": sc.name, "agents": sc.agents.count, "located": result.located,
        "collision": result.collision, "exit_code": result.exit_code,
        "launch_to_start_s": result.wall_launch_to_start_s,
        "start_to_offboard_s": result.t_all_offboard_s,
        "start_to_located_s": result.wall_start_to_located_s,
        "launch_to_located_s": result.wall_launch_to_located_s,
        "command_wall_s": wall,
        "sim_time_to_locate_s": ref.metrics[0].time_to_locate_s,
    }
    if result.t_all_offboard_s is not None and result.times is not None:
        keep = result.times >= result.t_all_offboard_s
        t = result.times[keep] - result.t_all_offboard_s
        c = centroid_path(result.positions[keep])
        rt, rc = np.asarray(ref.times), centroid_path(np.asarray(ref.positions[0]))
        d0 = path_distance(t, c, rt, rc)
        shift = best_time_shift(t, c, rt, rc)
        d = path_distance(t, c, rt, rc, shift_s=shift)
        out.update({"centroid_vs_sim_path_max_m": d.path_max_m, "centroid_vs_sim_path_mean_m": d.path_mean_m,
                    "centroid_vs_sim_time_max_m": d0.time_max_m, "centroid_vs_sim_time_mean_m": d0.time_mean_m,
                    "best_time_shift_s": shift,
                    "centroid_vs_sim_shifted_time_max_m": d.time_max_m,
                    "centroid_vs_sim_shifted_time_mean_m": d.time_mean_m})
    if args.json:
        print(json.dumps(out, default=float))
    else:
        for k, v in out.items():
            print(f"{k:30s} {v:.3f}" if isinstance(v, float) else f"{k:30s} {v}")
    return result.exit_code


if __name__ == "__main__":
    sys.exit(main())
