"""Errors the pipeline reports to people as one line (`path: what is wrong`)."""


class DataError(Exception):
    """Bad input data: the message names the file and the problem, e.g.
    ``frames_transfs/003/LH_Par_L_DtP.h5: tforms has 311 rows, frames has 312``."""


class ConfigError(Exception):
    """A configuration key or value that cannot work; the message names the key."""
