"""touchrig acquisition: rig files, sessions, clocks and the MCAP store."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("touchrig")
except PackageNotFoundError:  # running from a source tree without an install
    __version__ = "0+unknown"

__all__ = ["__version__"]
