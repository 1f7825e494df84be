"""Closed-loop simulation of the reactive UAV navigation NMPC (Lindqvist et al., IEEE TCST 2021).

Plant (RK4, optional model mismatch and estimate noise), 2D LiDAR, obstacle extraction from the
scan, obstacle selection and parameter packing, the NMPC and two potential-field baselines, the
20 Hz loop with its metrics, logs and figures. Command line: ``python -m sim run|demo``.
"""
from .controllers import ApfController, ApfGains, ControlOutput, NmpcController
from .lidar import Lidar, LidarConfig, Scan, cast_rays
from .loop import RunConfig, RunResult, make_controller, run_scenario
from .model import NOMINAL, ModelParams, NoiseModel, Plant, dynamics, euler_step, integrate, rk4_step
from .perception import (ExtractorConfig, IdealPerception, LidarPerception, Obstacles, ParameterLayout,
                         extract_obstacles, fit_circle, fit_line, select_obstacles)
from .scene import (SAFETY_DISTANCE, UAV_RADIUS, Scenario, ScenarioError, Scene, load_scenario,
                    scenario_from_dict)
from .solvers import SolverUnavailable, ensure_solver, load_solver, solvers_available

__all__ = [
    "ApfController", "ApfGains", "ControlOutput", "NmpcController",
    "Lidar", "LidarConfig", "Scan", "cast_rays",
    "RunConfig", "RunResult", "make_controller", "run_scenario",
    "NOMINAL", "ModelParams", "NoiseModel", "Plant", "dynamics", "euler_step", "integrate", "rk4_step",
    "ExtractorConfig", "IdealPerception", "LidarPerception", "Obstacles", "ParameterLayout",
    "extract_obstacles", "fit_circle", "fit_line", "select_obstacles",
    "SAFETY_DISTANCE", "UAV_RADIUS", "Scenario", "ScenarioError", "Scene", "load_scenario", "scenario_from_dict",
    "SolverUnavailable", "ensure_solver", "load_solver", "solvers_available",
]
