"""The package's version, apart from the package's ``__init__`` so that the modules it imports can
read it without importing the package (no import circle)."""
__version__ = "0.1.0"
