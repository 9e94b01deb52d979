"""Export errors: each names the file and what is wrong (the CLI prints it and exits with 2)."""

from flightstack.core.errors import PolicyError


class ExportError(PolicyError):
    """A model cannot be exported: not a model, not SAC, spaces that do not fit, parity failed."""
