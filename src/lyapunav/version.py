"""The installed version of the package, saved with every result: a reader knows what made it."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("lyapunav")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
    __version__ = "0.0.0"
