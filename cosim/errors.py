"""Domain exceptions.

Each carries a one-line message that names the file or key at fault; the CLI
prints it and exits with status 2.
"""


class CosimError(Exception):
    """Bad input the user can fix (exit status 2)."""


class ConfigError(CosimError):
    """An unknown key or an impossible value in the configuration."""


class NetworkError(CosimError):
    """A network file that cannot be read, converted or routed on."""


class DemandError(CosimError):
    """A request or demand file that cannot be used."""


class SolverError(CosimError):
    """An optimisation model that cannot be solved."""
