"""Exceptions raised by the toolchain, each with a plain message."""


class CodegenError(Exception):
    """Base class of the toolchain's errors."""


class ProblemError(CodegenError, ValueError):
    """The problem description is wrong: names the field and what was expected."""


class BuildError(CodegenError, RuntimeError):
    """Generating or compiling the C code failed."""


class SolverError(CodegenError, ValueError):
    """A solve request was rejected (wrong length, NaN or Inf, ...); nothing changed."""
