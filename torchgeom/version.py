"""The package's version, for code that must not import the package (its skill files); keep it
equal to ``pyproject.toml``'s (a test checks)."""

__version__ = "0.1.0"
