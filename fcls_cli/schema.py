"""Typed parameter schemas: one ``Param`` per settable key.

Every configurable thing in the tool (plant, controller, reference, sensors,
disturbances, safeguard, run, each compensator) declares its keys as a tuple
of :class:`Param`. The same declaration parses ``--set`` strings and TOML
values, checks bounds, lists valid keys in error messages, and documents the
units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fcls_cli.errors import UsageError

_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}
# what a typed value (TOML) of each kind must be, for messages
_KIND_NAMES = {float: "a number", int: "an integer", bool: "a boolean (true or false)",
               str: "text"}


@dataclass(frozen=True)
class Param:
    """One settable key.

    Parameters
    ----------
    name : str
        Key name as used in ``--set SECTION.NAME=VALUE`` and in TOML.
    kind : type
        ``float``, ``int``, ``bool`` or ``str``.
    default : object
        Default value (``None`` means "not set", e.g. a per-direction value
        that falls back to the symmetric one).
    units : str
        SI units, or ``""`` for dimensionless values.
    doc : str
        One-line description.
    low, high : float, optional
        Inclusive bounds for numbers.
    strict_low : bool
        If true, ``low`` is exclusive (the value must be greater).
    choices : tuple of str, optional
        Allowed values for strings.
    optional : bool
        ``None`` (written ``none`` on the command line) is allowed.
    finite : bool
        Numbers must be finite (the default); False lets ``inf`` mean "off".
    """

    name: str
    kind: type
    default: object
    units: str = ""
    doc: str = ""
    low: float | None = None
    high: float | None = None
    strict_low: bool = False
    choices: tuple[str, ...] | None = None
    optional: bool = False
    finite: bool = True

    def parse(self, raw, where, typed=False):
        """Convert ``raw`` (a string from ``--set`` or a TOML value) and check it.

        Parameters
        ----------
        raw : object
            Text to convert (``--set``), or a typed value (TOML, JSON).
        where : str
            The key as the message names it.
        typed : bool
            ``raw`` comes from a typed source (a TOML file): a string is only accepted
            for a text key, never converted (``duration = "2"`` is refused, naming the
            key and the type it needs).
        """
        value = raw
        if typed and isinstance(raw, str) and self.kind is not str:
            raise UsageError(f"{where}: must be {_KIND_NAMES[self.kind]}, not the string "
                             f"{shown(raw)}")
        if isinstance(raw, bool) and self.kind is not bool:
            raise UsageError(f"{where}: must be {_KIND_NAMES[self.kind]}, not the boolean "
                             f"{str(raw).lower()}")
        if isinstance(raw, str) and self.kind is not str:
            text = raw.strip()
            if self.optional and text.lower() in ("none", ""):
                return None
            try:
                if self.kind is bool:
                    low = text.lower()
                    if low not in _TRUE | _FALSE:
                        raise ValueError
                    value = low in _TRUE
                elif self.kind is int:
                    value = int(text)
                else:
                    value = float(text)
            except ValueError:
                raise UsageError(
                    f"{where}: {shown(raw)} is not a valid {self.kind.__name__}"
                ) from None
        elif value is None:
            if not self.optional:
                raise UsageError(f"{where}: a value is required")
            return None
        else:
            if self.kind is float and isinstance(value, int | float) and not isinstance(
                value, bool
            ):
                value = float(value)
            elif self.kind is int and isinstance(value, int) and not isinstance(value, bool):
                pass
            elif self.kind is int and isinstance(value, float) and value.is_integer():
                value = int(value)
            elif not isinstance(value, self.kind):
                raise UsageError(f"{where}: {shown(raw)} is not a valid {self.kind.__name__}")
        return self.check(value, where)

    def check(self, value, where):
        """Check bounds and choices of an already typed value; return it."""
        if value is None:
            if self.optional:
                return None
            raise UsageError(f"{where}: a value is required")
        if self.kind in (float, int):
            if isinstance(value, float) and math.isnan(value):
                raise UsageError(f"{where}: NaN is not allowed")
            if isinstance(value, float) and self.finite and math.isinf(value):
                raise UsageError(f"{where}: must be a finite number, got {value!r}")
            if self.low is not None:
                if self.strict_low and not value > self.low:
                    raise UsageError(f"{where}: must be > {self.low:g}, got {value:g}")
                if not self.strict_low and value < self.low:
                    raise UsageError(f"{where}: must be >= {self.low:g}, got {value:g}")
            if self.high is not None and value > self.high:
                raise UsageError(f"{where}: must be <= {self.high:g}, got {value:g}")
        if self.choices is not None and value not in self.choices:
            raise UsageError(f"{where}: {shown(value)} is not one of {', '.join(self.choices)}")
        return value


def shown(value, limit=200):
    """``repr(value)`` for a message, cut to ``limit`` characters."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def by_name(params):
    """Map name -> Param for a tuple of params."""
    return {p.name: p for p in params}


def defaults(params):
    """Return the default values of a tuple of params as a dict."""
    return {p.name: p.default for p in params}


def unknown_key_error(section, key, params):
    """The error for an unknown key, listing the valid ones."""
    valid = ", ".join(sorted(p.name for p in params))
    return UsageError(f"unknown key {section}.{key}; valid keys of [{section}]: {valid}")


def apply_values(section, current, values, params, where=None, typed=False):
    """Validate and merge ``values`` (a mapping) into ``current`` (a dict).

    Parameters
    ----------
    section : str
        Section name, for messages.
    current : dict
        Values so far; modified in place.
    values : mapping
        New raw values (strings or TOML scalars).
    params : tuple of Param
        The schema.
    where : str, optional
        Prefix for messages (e.g. the file the values came from).
    typed : bool or dict
        The values (True: all; a dict: its keys, each mapped to the file it came from,
        which the message names) come from a typed source (TOML): see
        :meth:`Param.parse`.
    """
    schema = by_name(params)
    for key, raw in values.items():
        if key not in schema:
            err = unknown_key_error(section, key, params)
            if where:
                err = UsageError(f"{where}: {err}")
            raise err
        source = typed.get(key) if isinstance(typed, dict) else where
        label = f"{section}.{key}" if source is None else f"{source}: {section}.{key}"
        strict = typed is True or (isinstance(typed, dict) and key in typed)
        current[key] = schema[key].parse(raw, label, typed=strict)
    return current
