"""Domain exceptions of selftrig_ros (one module, like rosbags' ``errors``).

Every exception derives from :class:`SelftrigError` and from the builtin that a caller
would naturally catch (``ValueError`` for bad values, ``TypeError`` for bad types), so
``except ValueError`` keeps working for code that does not know this package.
"""

from __future__ import annotations


class SelftrigError(Exception):
    """Base class of every error raised by selftrig_ros."""


class InvalidInputError(SelftrigError, ValueError):
    """A value (state, interval, parameter) is non-finite, out of range or malformed."""


class ShapeError(SelftrigError, ValueError):
    """An array does not have the shape the function documents."""


class ConfigError(SelftrigError, ValueError):
    """A configuration mapping has unknown keys or invalid values."""


class ConfigTypeError(ConfigError, TypeError):
    """A configuration value has the wrong type (a ConfigError too: ``except ConfigError`` sees
    every invalid configuration, ``except TypeError`` the wrong types)."""


class ModelFileError(SelftrigError):
    """A model or table file is missing, unreadable, corrupt or does not match the config."""


class BagFileError(SelftrigError):
    """A bag is missing or unreadable, or exists already where a new recording would go."""


class NotInitialisedError(SelftrigError, RuntimeError):
    """A stateful estimator was used before it was initialised (e.g. a particle filter)."""
