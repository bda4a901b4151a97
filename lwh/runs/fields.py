"""What a config dataclass declares about run identity, where its fields are declared:
a setting's neutral value (:func:`neutral`) and the settings in which the members of a
population may differ. It sits below the algorithms, which declare their settings with it;
:mod:`lwh.identity` reads it to key runs."""

from __future__ import annotations

import dataclasses
from typing import Any

#: The run settings (``RunContext`` fields, top-level config keys) in which the members of
#: one population may differ.
MEMBER_FIELDS = ("seed", "sigma_h", "beta")

#: The dataclass field metadata entry that holds a setting's neutral value.
NEUTRAL_METADATA = "key_neutral"
_DEFAULT = object()


def neutral(value: Any, *, default: Any = _DEFAULT) -> Any:
    """A config dataclass field for a setting added after runs were first keyed:
    ``reward_scale: float = neutral(1.0)``. ``value`` keeps the behaviour the earlier runs
    had; at it the setting is left out of the run key, and a checkpoint or a logged run
    that lacks the setting counts as having run at it. The default is ``value`` unless
    given (a default may change later; the neutral value never does). Scalars only."""
    if not (value is None or isinstance(value, bool | int | float | str)):
        raise TypeError(
            f"a neutral value is compared and logged as a scalar; got {value!r} "
            f"({type(value).__name__}): use None, a bool, an int, a float or a str"
        )
    return dataclasses.field(
        default=value if default is _DEFAULT else default, metadata={NEUTRAL_METADATA: value}
    )


def neutral_fields(schema: Any, prefix: str = "") -> dict[str, Any]:
    """The neutral values a config dataclass (class or instance) declares, as
    ``{prefix + field name: value}``; a field whose default is another dataclass (a
    group's schema) is walked with ``<field name>.`` added to the prefix.

    Raises:
        TypeError: ``schema`` is not a dataclass.
    """
    if not dataclasses.is_dataclass(schema):
        raise TypeError(f"neutral values are declared on dataclass fields; {schema!r} is not a dataclass")
    out: dict[str, Any] = {}
    for f in dataclasses.fields(schema):
        if NEUTRAL_METADATA in f.metadata:
            out[f"{prefix}{f.name}"] = f.metadata[NEUTRAL_METADATA]
        group = f.default_factory if f.default_factory is not dataclasses.MISSING else f.default
        if isinstance(group, type) and dataclasses.is_dataclass(group):
            out.update(neutral_fields(group, f"{prefix}{f.name}."))
    return out
