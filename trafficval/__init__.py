"""trafficval: validate level-k game-theoretic driver models against NGSIM traffic data."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("trafficval")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.1.0"

__all__ = ["__version__"]
