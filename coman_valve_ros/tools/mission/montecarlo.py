"""``coman-valve montecarlo``: randomised missions (valve pose, size and friction), one DDS domain per trial, and
their statistics as JSON."""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from coman_valve_ros.dds import DOMAIN_ID_ENV
from coman_valve_ros.tools.mission.config import MissionResult, ScenarioConfig
from coman_valve_ros.tools.mission.launcher import trial_domain
from coman_valve_ros.tools.mission.runner import run_mission
from coman_valve_ros.tools.progress import progress_bar


def montecarlo_configs(trials: int, seed: int, target_angle: float) -> list[ScenarioConfig]:
    """Randomised missions: distance 1-2 m, bearing +-30 deg, height 0.6-1.0 m, radius 0.1-0.2 m,
    friction 0.5-3 Nm."""
    rng = np.random.default_rng(seed)
    configs = []
    for k in range(trials):
        configs.append(ScenarioConfig(
            valve_distance=float(rng.uniform(1.0, 2.0)), valve_bearing=float(rng.uniform(-30.0, 30.0)),
            valve_height=float(rng.uniform(0.6, 1.0)), valve_radius=float(rng.uniform(0.1, 0.2)),
            friction=float(rng.uniform(0.5, 3.0)), target_angle=target_angle,
            rotate_step=min(ScenarioConfig.rotate_step, target_angle), seed=int(seed * 1000 + k), progress=False,
            plots=False, run_name=f'montecarlo_{seed}_{k:03d}'))
    return configs


def montecarlo_report(results: list[MissionResult]) -> dict[str, Any]:
    """Success rate, time per trial, angle error, peak hand forces and the failures (with their configs)."""
    ok = [r for r in results if r.success]
    return {
        'trials': len(results),
        'success_rate': len(ok) / len(results) if results else 0.0,
        'time_per_trial_s': {'median': float(np.median([r.wall_time for r in results])) if results else None,
                             'max': float(max((r.wall_time for r in results), default=0.0))},
        'angle_error_deg': {'median': float(np.median([abs(r.angle_turned_deg - r.target_angle_deg)
                                                       for r in results])) if results else None},
        'peak_force_hand_y_N': float(max((max(r.peak_force_hand_y.values(), default=0.0) for r in results),
                                         default=0.0)),
        'peak_force_hand_z_N': float(max((max(r.peak_force_hand_z.values(), default=0.0) for r in results),
                                         default=0.0)),
        'failures': [{'trial': k, 'reason': r.failure_reason, 'config': r.config}
                     for k, r in enumerate(results) if not r.success],
    }


def run_montecarlo(trials: int, seed: int, target_angle: float, processes: bool, record: bool,
                   output: str = '') -> int:
    """Run the trials (one JSON line each as they end), print the report (and write it to ``output``)."""
    results = []
    # A domain per trial, unless the user chose one ($ROS_DOMAIN_ID).
    own_domains = not os.environ.get(DOMAIN_ID_ENV, '').strip()
    configs = montecarlo_configs(trials, seed, target_angle)
    bar = progress_bar(None, len(configs), 'Monte Carlo', 'trial')
    for k, config in enumerate(configs):
        config.processes = processes
        config.record = record
        if own_domains:
            config.domain_id = trial_domain(k)
        r = run_mission(config)
        results.append(r)
        print(json.dumps({'trial': len(results), 'success': r.success, 'reason': r.failure_reason,
                          'angle_deg': round(r.angle_turned_deg, 1), 'wall_s': round(r.wall_time, 1)}),
              flush=True)
        bar.set_postfix_str(f'{sum(x.success for x in results)}/{len(results)} succeeded', refresh=False)
        bar.update(1)
    bar.close()
    text = json.dumps(montecarlo_report(results), indent=2, default=float)
    print(text)
    if output:
        Path(output).write_text(text)
    return 0
