"""codegen: a Python DSL that generates allocation-free C PANOC solvers for
parametric nonlinear MPC, with an in-process binding and socket clients.

    import codegen
    prob = codegen.Problem("uav_nav", nx=8, nu=3, horizon=40, ts=0.05)
    ...
    folder = codegen.build(prob)            # generated/uav_nav
    solver = codegen.load(folder)
    result = solver.solve(p, initial_guess=z)
"""
from .version import __version__  # noqa: E402
from .errors import BuildError, CodegenError, ProblemError, SolverError  # noqa: E402
from .problem import Problem, Stage, pos  # noqa: E402
from .settings import SolverSettings  # noqa: E402
from .nlp import Nlp  # noqa: E402
from .generator import build, generate, compile_folder  # noqa: E402
from .binding import Solver, SolverResult, load  # noqa: E402
from . import sets  # noqa: E402

__all__ = ["Problem", "Nlp", "Stage", "pos", "SolverSettings", "build", "generate", "compile_folder",
           "load", "Solver", "SolverResult", "CodegenError", "ProblemError", "BuildError",
           "SolverError", "sets", "__version__"]
