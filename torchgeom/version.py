"""The package's version (one place: the package, its skill files and the trial log read it)."""

__version__ = "0.1.0"
