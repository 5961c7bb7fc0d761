"""vaic: the command line on top of the stages (hoidata, retarget, ...)."""

__version__ = "0.1.0"
