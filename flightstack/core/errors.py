"""Errors the flight stack raises for bad input: each names what was wrong and where."""


class ConfigError(ValueError):
    """A mission config value is missing, unknown, of the wrong type or out of range."""


class PolicyError(ValueError):
    """An ONNX policy file is unreadable, lacks its metadata, or does not fit the mission."""
