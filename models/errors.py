"""The project's one exception family."""


class EddmError(ValueError):
    """A bad parameter, configuration or input; the message names the field and its valid range."""


class ConfigError(EddmError):
    """A configuration field is out of range or unknown."""
